"""Scripted tuning over handtune's REST API, the way a lab script drives it.

Upload a training session, train a decoder, optimise its per-DOF thresholds and gains, apply
them, nudge one DOF's threshold, and read the audit trail. Everything the dashboard does is
reachable like this.

    python examples/scripted_tuning.py --url http://127.0.0.1:8000 --token TOKEN [SESSION.npz]

Without SESSION.npz a participant is simulated locally (handtune.simulate) and uploaded.
The token is printed by `handtune serve` and kept in the data directory's `token` file.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import httpx


def wait_for(client: httpx.Client, job: dict, timeout_s: float = 120.0) -> dict:
    """Poll a job until it is done; raise with the server's message if it failed."""
    deadline = time.monotonic() + timeout_s
    while job["state"] not in ("done", "failed"):
        if time.monotonic() > deadline:
            raise TimeoutError(f"job {job['id']} still {job['state']} after {timeout_s} s")
        time.sleep(0.2)
        job = checked(client.get(f"/api/jobs/{job['id']}"))
    if job["state"] == "failed":
        raise RuntimeError(f"job {job['id']} ({job['kind']}) failed: {job['message']}")
    return job


def checked(response: httpx.Response) -> dict:
    """The JSON body, or an error carrying the API's own words."""
    if response.is_error:
        try:
            body = response.json()
            detail = f"{body.get('error')}: {body.get('detail')}"
        except ValueError:
            detail = response.text
        raise RuntimeError(f"{response.request.method} {response.request.url.path} -> "
                           f"{response.status_code} {detail}")
    return response.json()


def session_file(path: str | None, workdir: Path) -> Path:
    if path:
        return Path(path)
    from handtune.simulate import simulate_session

    out = workdir / "scripted-demo.npz"
    simulate_session(preset="amputee-emg", seed=7, trials=4, hold_s=2.0).save(out)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", nargs="?", help="format-1 session (.npz); default: simulate")
    parser.add_argument("--url", default=os.environ.get("HANDTUNE_URL", "http://127.0.0.1:8000"))
    parser.add_argument("--token", default=os.environ.get("HANDTUNE_TOKEN"))
    parser.add_argument("--dof", default="thumb_flex", help="the DOF whose threshold to nudge")
    args = parser.parse_args(argv)
    if not args.token:
        parser.error("--token (or HANDTUNE_TOKEN) is required")

    headers = {"Authorization": f"Bearer {args.token}", "X-Handtune-Actor": "scripted_tuning.py"}
    with httpx.Client(base_url=args.url, headers=headers, timeout=60.0) as client, \
            tempfile.TemporaryDirectory() as tmp:
        # 1. Upload a training session.
        path = session_file(args.session, Path(tmp))
        with path.open("rb") as f:
            session = checked(client.post(
                "/api/sessions", files={"file": (path.name, f, "application/octet-stream")}
            ))
        print(f"uploaded {session['id']}: {session['n_trials']} trials, "
              f"{session['channels']['neural']} neural + {session['channels']['emg']} emg channels")

        # 2. Train a decoder on the seed's per-movement half split.
        job = checked(client.post(f"/api/sessions/{session['id']}/decoders",
                                  json={"channels": 48, "seed": 0}))
        decoder_id = wait_for(client, job)["result"]["decoder"]
        decoder = checked(client.get(f"/api/decoders/{decoder_id}"))
        print(f"trained {decoder_id}: lag {decoder['lag_ms']:.0f} ms, selected "
              f"{decoder['selected']['neural']} neural + {decoder['selected']['emg']} emg")

        # 3. Optimise thresholds and gains DOF by DOF, then apply the result (an audited change).
        job = checked(client.post(f"/api/decoders/{decoder_id}/optimize", json={"mode": "per_dof"}))
        result = wait_for(client, job)["result"]
        before, after = result["before"]["kf"], result["after"]
        print(f"optimised in {result['timing_s']:.2f} s: unintended RMSE "
              f"{before['unintended_rmse']:.3f} (KF) -> {after['unintended_rmse']:.3f}, intended "
              f"{before['intended_rmse']:.3f} -> {after['intended_rmse']:.3f}")
        params = checked(client.post(f"/api/decoders/{decoder_id}/params/apply",
                                     json={"job": job["id"], "reason": "offline optimum"}))
        print(f"applied as parameter version {params['version']}")

        # 4. Nudge one DOF's positive threshold by +0.05, guarded by the version we saw.
        dof = next(d for d in params["dofs"] if d["name"] == args.dof)
        new_threshold = round(min(dof["threshold"]["pos"] + 0.05, 0.9), 4)
        params = checked(client.patch(
            f"/api/decoders/{decoder_id}/params/{args.dof}",
            json={"threshold": {"pos": new_threshold}, "reason": "participant reports jitter"},
            headers={"If-Match": str(params["version"])},
        ))
        print(f"{args.dof} threshold + -> {new_threshold} (version {params['version']})")

        # 5. Read the audit trail for this decoder and check its hash chain.
        rows = checked(client.get("/api/audit", params={"decoder": decoder_id}))
        for row in rows[-5:]:
            print(f"  {row['time']}  {row['source']:9s} {row['path']:28s} "
                  f"{row['old']} -> {row['new']}  ({row['reason'] or ''})")
        verify = checked(client.get("/api/audit/verify"))
        print(f"audit: {len(rows)} rows for {decoder_id}; chain intact: {verify['ok']}")
        if not verify["ok"] or rows[-1]["path"] != f"{args.dof}.threshold.pos":
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
