"""Hostile uploads against a real server, with its memory measured (prints a table; not a test).

A real server (uvicorn, the default settings: 1 GiB upload limit, 2 GiB import budget, worker
processes) on a temporary data directory; this process builds each hostile file, uploads it
and reads, per case, the peak resident memory of the server process and of its worker
processes (Linux ``VmHWM``, reset before each case through ``/proc/<pid>/clear_refs``). Then
the cases that are not files: a stalled body, a client that goes away, too many uploads at
once, a full disk (a small tmpfs, when this process may mount one), and ``kill -9`` of the
server.

    .venv/bin/python bench/hostile.py [--skip-limit] [--out TABLE.md]
"""

from __future__ import annotations

import argparse
import http.client
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import h5py
import hostile_requests
import numpy as np
import psutil
import scipy.io

from handtune.api.server import free_port

LAUNCH = """
import sys, uvicorn
from handtune.api import Settings, create_app
settings = Settings(data_dir=sys.argv[1], port=int(sys.argv[2]), live=False, frontend_dir=None)
uvicorn.run(create_app(settings), host="127.0.0.1", port=settings.port, log_level="warning")
"""
MiB = 1024**2
GiB = 1024**3


# -- the server ---------------------------------------------------------------------------------
class Server:
    def __init__(self, data: Path):
        self.data = data
        self.port = free_port()
        self.process = subprocess.Popen([sys.executable, "-c", LAUNCH, str(data), str(self.port)],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            try:
                conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=1)
                conn.request("GET", "/api/health")
                if conn.getresponse().status == 200:
                    break
            except OSError:
                time.sleep(0.1)
        else:
            raise RuntimeError("server did not start")
        self.token = (data / "token").read_text().strip()
        self.ps = psutil.Process(self.process.pid)
        deadline = time.monotonic() + 60
        while len(self.workers()) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)  # let the workers finish importing numpy & co.

    def workers(self) -> list[psutil.Process]:
        return [c for c in self.ps.children(recursive=True)
                if "resource_tracker" not in " ".join(c.cmdline())]

    def pids(self) -> list[int]:
        return [self.process.pid, *(w.pid for w in self.workers())]

    def reset_peaks(self) -> None:
        for pid in self.pids():
            try:
                Path(f"/proc/{pid}/clear_refs").write_text("5")
            except OSError:
                pass

    def peaks(self) -> tuple[float, float]:
        """(server, largest worker) peak RSS in MiB since :meth:`reset_peaks`."""
        def hwm(pid: int) -> float:
            try:
                for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                    if line.startswith("VmHWM:"):
                        return int(line.split()[1]) / 1024
            except OSError:
                pass
            return 0.0

        workers = [hwm(w.pid) for w in self.workers()]
        return hwm(self.process.pid), max(workers, default=0.0)

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(30)
            except subprocess.TimeoutExpired:
                self.process.kill()


def upload(server: Server, path: Path, name: str) -> tuple[int, dict]:
    boundary = "benchboundary"
    head = (f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="{name}"'
            "\r\nContent-Type: application/octet-stream\r\n\r\n").encode()
    tail = f"\r\n--{boundary}--\r\n".encode()
    size = path.stat().st_size
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=3600)
    conn.putrequest("POST", "/api/sessions")
    conn.putheader("Authorization", f"Bearer {server.token}")
    conn.putheader("Content-Type", f"multipart/form-data; boundary={boundary}")
    conn.putheader("Content-Length", str(len(head) + size + len(tail)))
    conn.endheaders()
    conn.send(head)
    with open(path, "rb") as f:
        while chunk := f.read(4 * MiB):
            conn.send(chunk)
    conn.send(tail)
    response = conn.getresponse()
    body = json.loads(response.read() or b"{}")
    conn.close()
    return response.status, body


# -- the files ------------------------------------------------------------------------------------
def write_npz(path: Path, arrays: dict, compressed: bool = False) -> Path:
    """Member by member; a callable value writes its own rows (big arrays, never in memory)."""
    mode = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with zipfile.ZipFile(path, "w", mode, allowZip64=True) as archive:
        for key, value in arrays.items():
            with archive.open(f"{key}.npy", "w", force_zip64=True) as f:
                if callable(value):
                    value(f)
                else:
                    np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
    return path


def rows_writer(shape: tuple[int, int], dtype: str, fill: Callable[[int, int], np.ndarray]):
    def write(f) -> None:
        np.lib.format.write_array_header_1_0(f, {"descr": np.dtype(dtype).str,
                                                 "fortran_order": False, "shape": shape})
        step = max(1, 8 * MiB // (shape[1] * np.dtype(dtype).itemsize))
        for start in range(0, shape[0], step):
            f.write(fill(start, min(step, shape[0] - start)).astype(dtype).tobytes())
    return write


def cue(t: int, dofs: int = 6, trials: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Kinematics (t, dofs) and bounds: ``trials`` trials, 2 of each movement."""
    kin = np.zeros((t, dofs), dtype=np.int8)
    length = max(2, t // (2 * trials))
    bounds = []
    for k in range(trials):
        start = (2 * k + 1) * length
        kin[start:start + length, k % dofs] = 1 if (k // dofs) % 2 == 0 else -1
        bounds.append((start, start + length))
    return kin, np.asarray(bounds, dtype=np.int64)


def format1(path: Path, t: int, c: int, dtype: str, compressed: bool, random: bool,
            kin_dtype: str = "f8") -> Path:
    kin, bounds = cue(t)
    rng = np.random.default_rng(0)
    fill = ((lambda a, n: np.abs(rng.standard_normal((n, c)))) if random
            else (lambda a, n: np.zeros((n, c))))
    return write_npz(path, {
        "features": rows_writer((t, c), dtype, fill), "kinematics": kin.astype(kin_dtype),
        "rate_hz": np.asarray(30.0), "trial_bounds": bounds,
        "channel_kinds": np.asarray(["emg"] * c), "dof_names": np.asarray(
            ["thumb_flex", "thumb_abd", "index_flex", "middle_flex", "wrist_flex", "wrist_pron"]),
    }, compressed)


def raw_small(**arrays) -> dict:
    base = {"kinematics": np.zeros((300, 1)), "kinematics_rate_hz": np.asarray(100.0),
            "trial_bounds_s": np.array([[0.5, 1.0], [1.5, 2.0]]),
            "dof_names": np.asarray(["thumb_flex"])}
    return {**base, **arrays}


def zip_bomb(path: Path) -> Path:
    buffer = io.BytesIO()
    np.savez(buffer, features=np.zeros((4, 2)), kinematics=np.zeros((4, 1)),
             rate_hz=np.asarray(30.0), trial_bounds=np.asarray([[0, 2]]),
             channel_kinds=np.asarray(["emg", "emg"]), dof_names=np.asarray(["thumb_flex"]))
    data = bytearray(buffer.getvalue())
    at = 0
    while (at := data.find(b"PK\x01\x02", at + 1)) != -1:
        n = int.from_bytes(data[at + 28:at + 30], "little")
        if bytes(data[at + 46:at + 46 + n]) == b"features.npy":
            data[at + 24:at + 28] = (0xFFFFFFFE).to_bytes(4, "little")
    path.write_bytes(bytes(data))
    return path


def never_written(path: Path) -> Path:
    with h5py.File(path, "w") as f:
        f.create_dataset("emg", shape=(32, 10_000_000), dtype="f8", chunks=(32, 10_000))
        f["emg_rate_hz"] = np.array([[1000.0]])
        f["kinematics"] = np.zeros((1, 300))
        f["kinematics_rate_hz"] = np.array([[100.0]])
        f["trial_bounds_s"] = np.array([[0.5, 1.5], [1.0, 2.0]])
        d = f.create_dataset("dof_names", data=np.array([[ord(ch)] for ch in "thumb_flex"],
                                                        dtype=np.uint16))
        d.attrs["MATLAB_class"] = np.bytes_("char")
    return path


def cell_v5(path: Path) -> Path:
    cell = np.empty((1, 1), dtype=object)
    cell[0, 0] = np.zeros((50_000, 1000))  # 400 MB
    kin, bounds = cue(600)
    scipy.io.savemat(path, {"features": np.ones((600, 3)), "kinematics": kin.astype(float),
                            "rate_hz": 30.0, "trial_bounds": bounds.astype(float),
                            "channel_kinds": np.asarray(["emg"] * 3, dtype=object),
                            "dof_names": np.asarray(["thumb_flex", "thumb_abd", "index_flex",
                                                     "middle_flex", "wrist_flex", "wrist_pron"],
                                                    dtype=object),
                            "channel_names": cell}, do_compression=True)
    return path


def cell_v73(path: Path) -> Path:
    with h5py.File(path, "w") as f:
        target = f.create_dataset("#refs#/a", shape=(50_000, 1000), dtype="f8",
                                  chunks=(1000, 1000), compression="gzip")
        target.attrs["MATLAB_class"] = np.bytes_("double")
        names = f.create_dataset("channel_names", data=np.array([[target.ref]] * 3,
                                                                dtype=h5py.ref_dtype))
        names.attrs["MATLAB_class"] = np.bytes_("cell")
        f["features"] = np.ones((3, 600))
        f["kinematics"] = np.zeros((6, 600))
    return path


def many_members(path: Path) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        for i in range(100_000):
            archive.writestr(f"m{i}.npy", b"")
    return path


# -- the cases -----------------------------------------------------------------------------------
def file_cases(work: Path, limit: bool) -> list[tuple[str, Callable[[], Path], str]]:
    t_limit = (GiB - 2 * MiB) // (8 * (720 + 6))  # a float64 720-channel session at the limit
    cases = [
        ("format-1 720 channels float64, at the 1 GiB limit",
         lambda: format1(work / "limit.npz", t_limit, 720, "f8", False, True), "limit.npz"),
        ("format-1 uint8 compressed: 128 MiB declared, 1 GiB as float64",
         lambda: format1(work / "u8.npz", 186_000, 720, "u1", True, False, "i1"), "u8.npz"),
        ("format-1 uint8 compressed at the limit: 7.8 GiB as float64",
         lambda: format1(work / "u8big.npz", 1_450_000, 720, "u1", True, False, "i1"),
         "u8big.npz"),
    ] if limit else []
    cases += [
        ("zip bomb: 4 GB declared in the zip directory", lambda: zip_bomb(work / "bomb.npz"),
         "bomb.npz"),
        ("zip of 100,000 members", lambda: many_members(work / "members.npz"), "members.npz"),
        ("raw: 2 KB declaring 20 million electrodes", lambda: write_npz(
            work / "spikes.npz", raw_small(spike_times=np.array([0.1]),
                                           spike_electrodes=np.array([0]),
                                           neural_electrodes=np.asarray(20_000_000)), True),
         "spikes.npz"),
        ("raw: 3,000 EMG channels, pairs need 7.8 GiB", lambda: write_npz(
            work / "emg3000.npz", raw_small(emg=rows_writer((7700, 3000), "f8",
                                                            lambda a, n: np.zeros((n, 3000))),
                                            emg_rate_hz=np.asarray(1000.0)), True),
         "emg3000.npz"),
        ("v7.3: a never-written 2.4 GiB emg dataset", lambda: never_written(work / "never.mat"),
         "never.mat"),
        ("v5: a cell array hiding a 400 MB matrix", lambda: cell_v5(work / "cell.mat"),
         "cell.mat"),
        ("v7.3: a cell array hiding a 400 MB matrix", lambda: cell_v73(work / "cell73.mat"),
         "cell73.mat"),
        ("meta JSON nested 200,000 deep", lambda: write_npz(
            work / "meta.npz", {**_small_session(),
                                "meta": np.asarray("[" * 200_000 + "]" * 200_000)}),
         "meta.npz"),
        ("zero DOFs", lambda: write_npz(work / "dofs.npz", {
            **_small_session(), "kinematics": np.zeros((600, 0)),
            "dof_names": np.asarray([], dtype="<U1")}), "dofs.npz"),
        ("a movement with a single trial", lambda: write_npz(work / "single.npz", {
            **_small_session(), "trial_bounds": np.array([[10, 20]])}), "single.npz"),
        ("not a MATLAB file (.mat of text)", lambda: _text(work / "x.mat"), "x.mat"),
        ("empty file", lambda: _empty(work / "e.npz"), "e.npz"),
    ]
    return cases


def _small_session() -> dict:
    kin, bounds = cue(600)
    return {"features": np.abs(np.random.default_rng(1).standard_normal((600, 8))),
            "kinematics": kin.astype(float), "rate_hz": np.asarray(30.0),
            "trial_bounds": bounds, "channel_kinds": np.asarray(["emg"] * 8),
            "dof_names": np.asarray(["thumb_flex", "thumb_abd", "index_flex", "middle_flex",
                                     "wrist_flex", "wrist_pron"])}


def _text(path: Path) -> Path:
    path.write_bytes(b"definitely not MATLAB\n" * 20)
    return path


def _empty(path: Path) -> Path:
    path.write_bytes(b"")
    return path


def _stalled(server: Server, length: int = 10**6, close: bool = False) -> tuple[int, str]:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=300)
    sock.sendall((f"POST /api/sessions HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\n"
                  f"Authorization: Bearer {server.token}\r\n"
                  "Content-Type: multipart/form-data; boundary=b\r\n"
                  f"Content-Length: {length}\r\n\r\n--b\r\nContent-Disposition: form-data; "
                  'name="file"; filename="slow.npz"\r\n\r\n').encode() + b"\0" * 5000)
    if close:
        tmp = server.data / "tmp"
        deadline = time.monotonic() + 30
        while not any(p.suffix == ".upload" for p in tmp.iterdir()):
            if time.monotonic() > deadline:
                break
            time.sleep(0.01)
        sock.close()
        while any(p.suffix == ".upload" for p in tmp.iterdir()):
            time.sleep(0.01)
        return 0, "temporary file removed"
    data = b""
    while b"\r\n\r\n" not in data or not data.rstrip().endswith(b"}"):
        chunk = sock.recv(65536)
        if not chunk:
            break
        data += chunk
    sock.close()
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), json.loads(body)["detail"]


def row(name: str, status: int | str, detail: str, seconds: float, server: float,
        workers: float) -> str:
    detail = detail.replace("|", "/")
    if len(detail) > 90:
        detail = detail[:87] + "..."
    return (f"| {name} | {status} {detail} | {seconds:.2f} | {server:.0f} | {workers:.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-limit", action="store_true",
                        help="leave out the three 1 GiB-class cases (minutes of disk I/O)")
    parser.add_argument("--only-requests", action="store_true",
                        help="only the hostile requests (bodies, sign-in race), not the files")
    parser.add_argument("--out", default=None, help="also write the table to this file")
    args = parser.parse_args()
    if args.only_requests:
        requests_only(args.out)
        return
    lines = [("| case | answer | time (s) | server peak RSS (MiB) | largest worker peak RSS "
              "(MiB) |"), "|---|---|---|---|---|"]
    root = Path(tempfile.mkdtemp(prefix="hostile-"))
    try:
        server = Server(root / "data")
        work = root / "files"
        work.mkdir()
        warm = write_npz(work / "warm.npz", _small_session())
        status, body = upload(server, warm, "warm.npz")  # the worker's first import
        assert status == 201, body
        server.reset_peaks()
        idle_server, idle_worker = server.peaks()
        lines.append(row("(idle, after start and one small upload)", "", "", 0.0, idle_server,
                         idle_worker))
        for name, build, filename in file_cases(work, not args.skip_limit):
            path = build()
            size = path.stat().st_size
            server.reset_peaks()
            started = time.perf_counter()
            status, body = upload(server, path, filename)
            seconds = time.perf_counter() - started
            peak_server, peak_worker = server.peaks()
            detail = body.get("detail", "") if status >= 400 else (
                f"stored {body.get('size_bytes', 0) / MiB:.0f} MiB")
            lines.append(row(f"{name} ({size / MiB:.1f} MiB file)", status, detail, seconds,
                             peak_server, peak_worker))
            print(lines[-1], flush=True)
            path.unlink()
            if status == 201:
                conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=60)
                conn.request("DELETE", f"/api/sessions/{body['id']}",
                             headers={"Authorization": f"Bearer {server.token}"})
                conn.getresponse().read()
        for name, kwargs in (("stalled body (nothing sent after 5 KB)", {}),
                             ("client goes away mid-body", {"close": True})):
            server.reset_peaks()
            started = time.perf_counter()
            status, detail = _stalled(server, **kwargs)
            lines.append(row(name, status or "-", detail, time.perf_counter() - started,
                             *server.peaks()))
            print(lines[-1], flush=True)
        # too many at once: 4 stalled uploads, then a fifth
        socks = []
        for _ in range(4):
            s = socket.create_connection(("127.0.0.1", server.port), timeout=60)
            s.sendall((f"POST /api/sessions HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer "
                       f"{server.token}\r\nContent-Type: multipart/form-data; boundary=b\r\n"
                       "Content-Length: 1000000\r\n\r\n--b\r\nContent-Disposition: "
                       'form-data; name="file"; filename="slow.npz"\r\n\r\n').encode()
                      + b"\0" * 1000)
            socks.append(s)
        while sum(p.suffix == ".upload" for p in (server.data / "tmp").iterdir()) < 4:
            time.sleep(0.01)
        small = write_npz(work / "small.npz", _small_session())
        started = time.perf_counter()
        status, body = upload(server, small, "small.npz")
        lines.append(row("a 5th upload while 4 are in progress", status, body.get("detail", ""),
                         time.perf_counter() - started, *server.peaks()))
        print(lines[-1], flush=True)
        for s in socks:
            s.close()
        # kill -9 with an upload half received: how long the workers outlive the server, and
        # what the restart finds
        half = socket.create_connection(("127.0.0.1", server.port), timeout=60)
        half.sendall((f"POST /api/sessions HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer "
                      f"{server.token}\r\nContent-Type: multipart/form-data; boundary=b\r\n"
                      "Content-Length: 1000000\r\n\r\n--b\r\nContent-Disposition: "
                      'form-data; name="file"; filename="half.npz"\r\n\r\n').encode()
                     + b"\0" * 100_000)
        while not any(p.suffix == ".upload" for p in (server.data / "tmp").iterdir()):
            time.sleep(0.01)
        workers = server.workers()
        started = time.perf_counter()
        os.kill(server.process.pid, signal.SIGKILL)
        server.process.wait()
        while any(w.is_running() and w.status() != psutil.STATUS_ZOMBIE for w in workers):
            time.sleep(0.01)
        lines.append(row(f"kill -9 of the server ({len(workers)} workers)", "-",
                         "every worker ended", time.perf_counter() - started, 0, 0))
        print(lines[-1], flush=True)
        half.close()
        before = len(list((root / "data" / "tmp").iterdir()))
        started = time.perf_counter()
        again = Server(root / "data")
        left = [p.name for p in (root / "data" / "tmp").iterdir()]
        lines.append(row("restart at once after kill -9", "-",
                         f"tmp/ held {before} partial upload(s), now {len(left)}",
                         time.perf_counter() - started, *again.peaks()))
        again.stop()
        lines.extend(full_disk(root, work))
        lines += ["", *requests_table(root / "requests")]
    finally:
        shutil.rmtree(root, ignore_errors=True)
    table = "\n".join(lines)
    print("\n" + table)
    if args.out:
        Path(args.out).write_text(table + "\n")


def requests_table(data: Path) -> list[str]:
    """The cases of :mod:`hostile_requests`, on servers of their own."""
    count = iter(range(1000))

    def start() -> Server:
        return Server(data / f"server{next(count)}")

    rows = hostile_requests.body_cases(start)
    server = start()
    try:
        rows += hostile_requests.sign_in_race(server)
    finally:
        server.stop()
    return hostile_requests.table(rows)


def requests_only(out: str | None) -> None:
    root = Path(tempfile.mkdtemp(prefix="hostile-"))
    try:
        table = "\n".join(requests_table(root / "data"))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(table)
    if out:
        Path(out).write_text(table + "\n")


def full_disk(root: Path, work: Path) -> list[str]:
    """A data directory on a 48 MiB tmpfs: a 64 MiB upload is 507; space returns, it works."""
    mount = root / "tiny"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=48m", "tmpfs", str(mount)],
                          capture_output=True, check=False)
    if done.returncode != 0:
        return ["| full disk | (skipped: cannot mount a tmpfs here) | | | |"]
    out = []
    try:
        server = Server(mount / "data")
        big = format1(work / "big.npz", 11_000, 720, "f8", False, True)  # ~61 MiB
        server.reset_peaks()
        started = time.perf_counter()
        status, body = upload(server, big, "big.npz")
        left = [p.name for p in (mount / "data" / "tmp").iterdir()]
        out.append(row(f"full disk: {big.stat().st_size / MiB:.0f} MiB upload to a 48 MiB "
                       "tmpfs", status, body.get("detail", "") + f" (tmp/ holds {len(left)})",
                       time.perf_counter() - started, *server.peaks()))
        small = write_npz(work / "small.npz", _small_session())
        started = time.perf_counter()
        status, body = upload(server, small, "small.npz")
        out.append(row("then a small upload (space is there again)", status,
                       "" if status != 201 else "stored", time.perf_counter() - started,
                       *server.peaks()))
        server.stop()
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True, check=False)
    for line in out:
        print(line, flush=True)
    return out


if __name__ == "__main__":
    main()
