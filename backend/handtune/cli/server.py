"""``handtune serve`` runs the dashboard server; ``handtune demo`` fills its store."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

from ..movements import TRAINING  # the training session's phases (imports nothing)
from .common import CommandError, _score_table, add_data_dir, by_cli
from .common import data_dir as resolve_data_dir


def _cmd_serve(args: argparse.Namespace) -> None:
    import uvicorn

    from ..api import Settings, create_app
    from ..api.auth import load_or_create_token
    from ..api.server import page_url, redact_access_log

    data_dir = resolve_data_dir(args)
    # A taken port is said before anything is printed or written, in one line with the option
    # (or the Makefile's variable) and a port that is free.
    from ..store.datadir import check_data_dir

    taken = (args.port, args.viser_port)
    problem = _port_hint(args.host, args.port, "--port", taken) or (
        _port_hint(args.host, args.viser_port, "--viser-port", taken) if args.viser_port
        else None)
    if problem:
        raise CommandError(problem)
    if args.audit_key:  # every store this process opens (the first start's too) uses it
        from ..store.seals import KEY_ENV

        os.environ[KEY_ENV] = str(Path(args.audit_key).resolve())
    # An audit key without its database is a lost store, not a first start: refused before the
    # token or anything else is written (the sealed-database-without-key case in _first_start).
    check_data_dir(data_dir, create=True)
    token = _first_start(data_dir, load_or_create_token(data_dir))
    settings = Settings(
        data_dir=data_dir, host=args.host, port=args.port, viser_port=args.viser_port,
        demo=args.demo, token=token,
        audit_key_file=Path(args.audit_key) if args.audit_key else None,
    )
    app = create_app(settings)
    print(f"handtune {settings.data_dir.resolve()}: open the dashboard at\n\n    "
          f"{page_url(settings)}\n\n(it signs you in as admin; the token is kept in "
          f"{data_dir / 'token'}; accounts: `handtune users --help`)", flush=True)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: listening on {args.host}: put TLS in front of it (docs/security.md); "
              "the printed address signs anyone in as admin", file=sys.stderr)
    redact_access_log()
    uvicorn.run(app, host=args.host, port=args.port, log_level="info")


# Under make (``make serve``) a port is the variable of the Makefile, not the option.
MAKE_SETTING = {"--port": "PORT", "--viser-port": "VISER_PORT"}


def _port_hint(host: str, port: int, option: str, taken: tuple[int | None, ...]) -> str | None:
    """None when ``port`` can be bound, else one sentence saying why with a port to use
    instead: the next one that can be bound and is not the other option's, named the way the
    caller sets it (``--port 8001``, or ``make serve PORT=8001`` when make runs it)."""
    from ..api.server import port_problem

    problem = port_problem(host, port, option)
    if problem is None:
        return None
    setting = f"make serve {MAKE_SETTING[option]}=" if os.environ.get("MAKELEVEL") else \
        f"{option} "
    why, sep, _ = problem.partition("; start with another one")
    if not sep:  # not a taken port (e.g. a bad address): no port to suggest
        return problem.replace(f"another {option}", f"another port ({setting.strip()}...)")
    free = next((p for p in range(port + 1, min(port + 200, 65536))
                 if p not in taken and port_problem(host, p, option) is None), None)
    if free is None:
        return f"{why}; start with another one ({setting.strip()}...)"
    return f"{why}; start with another one, e.g. {setting}{free}"


def _first_start(data_dir: Path, token: str) -> str:
    """The first admin and its printed token (handtune.api.firststart), before printing."""
    from ..api.firststart import ensure_admin
    from ..store.audit import AuditLog
    from ..store.datadir import open_database
    from ..store.users import UserRepository

    db = open_database(data_dir, create=True)
    try:
        return ensure_admin(UserRepository(db, AuditLog(db)), token, data_dir)
    finally:
        db.close()


def _cmd_demo(args: argparse.Namespace) -> None:
    """Simulate a participant into the store and train a decoder there (the server's own
    services), so both appear in the dashboard of ``handtune serve --data-dir`` the same."""
    from .. import services
    from ..evaluate import evaluate_decoder
    from ..simulate import simulate_session
    from ..store import Store, session_summary

    started = time.perf_counter()
    session = simulate_session(preset=args.preset, seed=args.seed, trials=args.trials,
                               hold_s=args.hold)
    if args.participant:
        session.meta["participant"] = args.participant
    # Trained before anything is stored: a session that cannot train leaves the store alone.
    trained = services.train(session, channels=args.channels, seed=0, protocol="paper")
    store = Store(resolve_data_dir(args))  # the demo may make the store (make demo first)
    try:
        tmp = store.tmp_path(".npz")
        session.save(tmp)
        row = store.add_session(tmp, session_summary(session), original_name=None,
                                source="demo", session=session, by=by_cli())
        decoder = services.store_trained(store, trained, session_id=row["id"], actor="demo",
                                         source="cli")
        model = store.decoder_model(decoder["id"])
    finally:
        store.close()
    scores = evaluate_decoder(model, session, traces=False)
    print(f"stored session {row['id']} ({row.get('participant') or args.preset}, "
          f"{row['n_trials']} trials) and decoder {decoder['id']} (lag {decoder['lag_samples']} "
          f"samples, {decoder['channels']} channels) in {resolve_data_dir(args)} "
          f"in {time.perf_counter() - started:.1f} s")
    print(f"test trials ({len(scores['trials'])}):")
    print("\n".join(_score_table([("plain KF", scores["kf"]), ("default MKF", scores["mkf"])])))
    print(f"open it: handtune serve --data-dir {resolve_data_dir(args)} (Sessions and Tune "
          "show both)")


def add_serve_parser(commands: Any) -> None:
    """Register ``handtune serve``."""
    p = commands.add_parser("serve", help="run the dashboard server (REST API and page)")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--viser-port", type=int, default=8080, help="the 3D hand viewer's port")
    add_data_dir(p, "database, token, sessions and decoders; made on a first start")
    p.add_argument("--demo", action="store_true",
                   help="on a first start, simulate a participant and train a decoder")
    p.add_argument("--audit-key", default=None, metavar="FILE",
                   help="the audit trail's key file (default: $HANDTUNE_AUDIT_KEY_FILE or "
                        "DIR/audit.key, made on first start)")
    p.set_defaults(func=_cmd_serve)


def add_demo_parser(commands: Any) -> None:
    """Register ``handtune demo``."""
    p = commands.add_parser("demo", help="simulate a participant and train a decoder into "
                                         "the dashboard's store")
    add_data_dir(p, "the store `handtune serve` uses (made when there is none)")
    p.add_argument("--preset", default="amputee-emg",
                   choices=["amputee-emg", "amputee-neural", "intact-semg"])
    p.add_argument("--seed", type=int, default=0, help="which simulated participant")
    p.add_argument("--trials", type=int, default=TRAINING.trials, help="trials per movement")
    p.add_argument("--hold", type=float, default=TRAINING.hold_s, help="hold time of each cue (s)")
    p.add_argument("--channels", type=int, default=48)
    p.add_argument("--participant", default=None, help="a name for the session")
    p.set_defaults(func=_cmd_demo)
