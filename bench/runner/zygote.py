"""Worker processes, forked from a warm "zygote" so a run never pays for the imports.

A worker is forked, on request, from a zygote: a `python -c` process (not multiprocessing:
spawn re-imports the parent's __main__, which breaks for `python -c`/stdin parents) started
once per sweeping process, in its own session, with the BLAS/OpenMP thread variables at 1.
It imports the plant, the controllers and every solver backend, then waits single-threaded,
having solved nothing, so a fork copies no solver state or thread pool (the reasoning of
multiprocessing's forkserver). A fresh worker is ready in milliseconds instead of the
seconds of those imports, so replacing a crashed or killed worker costs nothing, and the
zygote serves every later sweep of the process. A worker speaks length-prefixed pickles
over two pipes whose parent ends the zygote passes over a Unix socket; the zygote reaps its
workers, removes their step files (``bench.runner.steps``) and reports their exit codes, and
when it ends (with the sweeping process) its workers are killed (Linux) and their step files
removed. A worker's output (solver banners, also from C) goes to
<store>/workers.log (for Dask: the Dask worker's log).
"""
from __future__ import annotations

import atexit
import os
import pickle
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import traceback
from typing import Any

from bench.runner.plugins import load_plugins
from bench.runner.run import execute_run
from bench.runner.steps import _STEPS, step_file
from bench.runner.threads import THREAD_DEFAULTS

_HEADER = struct.Struct("!Q")
ZYGOTE_START_TIMEOUT = 300.0  # s for the zygote's imports (a few seconds here)


def _send(f, obj) -> None:
    blob = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(_HEADER.pack(len(blob)) + blob)
    f.flush()


def _recv(f):
    head = f.read(_HEADER.size)
    if len(head) < _HEADER.size:
        raise EOFError("worker closed its pipe")
    n = _HEADER.unpack(head)[0]
    blob = f.read(n)
    if len(blob) < n:
        raise EOFError("worker died mid-message")
    return pickle.loads(blob)


def _serve(proto_in, proto_out) -> None:
    """A worker's loop: load the plugins, say "ready", then (run_fn, spec, limit, keep) ->
    result until told to stop. A plugin that fails to load ends the worker (see _Slot)."""
    load_plugins()
    _STEPS.to_file(step_file(os.getpid()))
    _send(proto_out, "ready")
    while True:
        try:
            msg = _recv(proto_in)
        except EOFError:
            return
        if msg is None:
            return
        fn, spec, limit, keep = msg
        _send(proto_out, (fn or execute_run)(spec, time_limit=limit, keep_trace=keep))


def _warm_up() -> None:
    """Import the plant, controllers and every solver backend (and probe them) once, in the
    zygote, so that no worker's run spends its time limit on imports."""
    try:
        import bench.metrics  # noqa: F401
        import problems.controllers  # noqa: F401
        import problems.scenarios  # noqa: F401
        from bench.suites import installed_backends

        installed_backends()
    except Exception:  # a broken import shows in the run that needs it, with its traceback
        pass


def _worker_env() -> dict[str, str]:
    env = dict(os.environ)
    for k, v in THREAD_DEFAULTS.items():
        env.setdefault(k, v)
    return env


def _zygote_main(fd: int) -> None:
    """Entry point of the zygote (see above): warm up, then fork workers until the sweeping
    process closes the socket."""
    import select

    sock = socket.socket(fileno=fd)
    os.dup2(2, 1)  # anything printed goes to the log, never into a protocol
    sys.stdout = sys.stderr
    path = pickle.loads(sock.recv(1 << 20))
    sys.path[:] = list(path) + [p for p in sys.path if p not in path]  # import what the parent imports
    _warm_up()
    wake_r, wake_w = os.pipe()  # a worker's end wakes the loop at once (SIGCHLD)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    sock.send(pickle.dumps(("ready", os.getpid())))
    workers: set[int] = set()
    try:
        while True:
            _reap(sock, workers)
            readable = select.select([sock, wake_r], [], [], 1.0)[0]
            if wake_r in readable:
                os.read(wake_r, 4096)
            if sock not in readable:
                continue
            blob = sock.recv(1 << 20)
            msg = pickle.loads(blob) if blob else None
            if msg is None:
                return
            workers.add(_fork_worker(sock, *msg[1:], zygote_fds=(wake_r, wake_w)))
    finally:  # the workers left die with the zygote (_die_with_parent): their step files go now
        for pid in workers:
            _remove_step_file(pid)


def _reap(sock, workers: set[int]) -> None:
    """Collect exited workers, remove their step files, and report ("exited", pid, exit
    code; -N for signal N): once the sweeping process knows a worker has ended, its step
    file is gone, however the worker ended (stopped, crashed, killed by the watchdog)."""
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        workers.discard(pid)
        _remove_step_file(pid)
        sock.send(pickle.dumps(("exited", pid, os.waitstatus_to_exitcode(status))))


def _remove_step_file(pid: int) -> None:
    try:
        os.unlink(step_file(pid))
    except OSError:  # never written (the worker died while starting), or already gone
        pass


def _fork_worker(sock, path: list[str], env: dict[str, str], log: str | None, *,
                 zygote_fds: tuple[int, ...] = ()) -> int:
    """Fork one worker; send the sweeping process its pid and its pipes' ends. Returns the pid."""
    req_r, req_w = os.pipe()
    resp_r, resp_w = os.pipe()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            sock.close()
            for fd in (req_w, resp_r, *zygote_fds):
                os.close(fd)
            signal.set_wakeup_fd(-1)
            signal.signal(signal.SIGCHLD, signal.SIG_DFL)
            _die_with_parent()
            if log:
                out = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
                os.dup2(out, 1)
                os.dup2(out, 2)
                os.close(out)
            os.environ.clear()
            os.environ.update(env)
            sys.path[:] = list(path) + [p for p in sys.path if p not in path]
            _serve(os.fdopen(req_r, "rb"), os.fdopen(resp_w, "wb"))
            code = 0
        except BaseException:
            traceback.print_exc()
        finally:
            sys.stderr.flush()
            os._exit(code)
    os.close(req_r)
    os.close(resp_w)
    socket.send_fds(sock, [pickle.dumps(("forked", pid))], [resp_r, req_w])
    os.close(resp_r)
    os.close(req_w)
    return pid


def _die_with_parent() -> None:
    """Linux: be killed when the zygote ends (it ends with the sweeping process)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except Exception:
        pass


class _Zygote:
    """The sweeping process' end of the zygote (see above); one per process, shared by threads."""

    def __init__(self, log: str | None) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        out = open(log, "ab") if log else None
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", f"import bench.runner.zygote as r; r._zygote_main({theirs.fileno()})"],
                pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, stdout=out, stderr=out,
                env=_worker_env(), start_new_session=True)
        finally:
            theirs.close()
            if out is not None:
                out.close()
        self.sock, self.log = ours, log
        self.lock = threading.Lock()
        self.exits: dict[int, int] = {}
        ours.send(pickle.dumps(list(sys.path)))
        got = self._next(ZYGOTE_START_TIMEOUT)
        if got is None or got[0][0] != "ready":
            self.close()
            raise RuntimeError(f"the worker zygote did not start; {_where(log)}")

    def _next(self, timeout: float, *, exits: bool = False):
        """The next message with its file descriptors, or None on timeout or when the zygote
        is gone. Exit reports are kept in ``exits`` (and returned only if ``exits``)."""
        import select

        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left < 0 or not select.select([self.sock], [], [], left)[0]:
                return None
            data, fds, _, _ = socket.recv_fds(self.sock, 1 << 16, 2)
            if not data:
                return None
            msg = pickle.loads(data)
            if msg[0] == "exited":
                self.exits[msg[1]] = msg[2]
                if not exits:
                    continue
            return msg, fds

    def spawn(self, log: str | None) -> tuple[int, Any, Any]:
        """A new worker: (pid, its request pipe, its answer pipe)."""
        with self.lock:
            try:
                self.sock.send(pickle.dumps(("fork", list(sys.path), _worker_env(), log)))
                got = self._next(60.0)
            except OSError:
                got = None
        if got is None or got[0][0] != "forked":
            raise RuntimeError(f"the worker zygote died; {_where(self.log)}")
        (_, pid), (resp_r, req_w) = got
        return pid, os.fdopen(req_w, "wb"), os.fdopen(resp_r, "rb")

    def exit_code(self, pid: int, timeout: float = 0.0) -> int | None:
        """The exit code of worker ``pid`` once it has ended (waiting up to ``timeout`` s), else None."""
        end = time.monotonic() + timeout
        with self.lock:
            while pid not in self.exits:
                if self._next(max(0.0, end - time.monotonic()), exits=True) is None:
                    break
            return self.exits.get(pid)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        try:
            self.sock.close()
        finally:
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()


_ZYGOTE: list[_Zygote] = []  # this process' zygote, started by the first sweep that needs one
_ZYGOTE_LOCK = threading.Lock()


def _zygote(log: str | None) -> _Zygote:
    with _ZYGOTE_LOCK:
        if not (_ZYGOTE and _ZYGOTE[0].alive()):
            _ZYGOTE[:] = [_Zygote(log)]
            atexit.register(_ZYGOTE[0].close)
        return _ZYGOTE[0]


def _where(log: str | None) -> str:
    return f"its output is in {log}" if log else "its output is above"
