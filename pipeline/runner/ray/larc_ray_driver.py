#!/usr/bin/env python3
"""larc's Ray driver: runs the tasks of a larc run as Ray Core tasks, one subprocess each.

`larc run PIPELINE --out RUN --engine ray` writes RUN/.larc/plan.json, this file next to it,
and a driver plan, and starts this script with the Python that has Ray (`--ray-python`,
`LARC_RAY_PYTHON`). Everything a task computes is computed by the larc binary it runs
(`larc task RUN ID`); this script only schedules: dependencies, retries, progress. Ray retries
a task whose worker or node died (`--max-retries`); a task whose larc exited non-zero is a
failure, never a success, and the tasks after it are skipped.

    larc_ray_driver.py PLAN.json [--address ADDR] [--num-cpus N] [--temp-dir DIR]
                       [--max-retries N] [--retry-failed N] [--strategy SPREAD|DEFAULT]

PLAN.json:
    {"state": "/shared/path/RUN/.larc",     # attempt markers go to STATE/attempts/ (optional)
     "tasks": [{"id": "frontend/day_left/0", "argv": ["larc", "task", RUN, ID],
                "deps": ["..."],            # ids that must have succeeded first
                "cwd": "...", "env": {...},  # optional
                "timeout": 600,              # optional, seconds (the subprocess is killed)
                "resources": {"node2": 1}}]} # optional custom resources (pins to nodes)

Progress: one JSON object per line on stdout (nothing else is ever written there):
    {"event": "connecting", "address": ADDR}   # the address answers as a Ray head; ray.init
    {"event": "start", "tasks": N, "nodes": [...], "gcs": "HOST:PORT"}
    {"event": "error", "error": "..."}          # the run cannot go on (Ray unreachable, ...)
    {"event": "submitted", "task": ID}
    {"event": "done", "task": ID, "node": NODE_ID, "attempts": K, "seconds": S, "stdout": "..."}
    {"event": "failed", "task": ID, "error": "...", "exit_code": C|null, "stderr": "..."}
    {"event": "skipped", "task": ID, "because": DEP_ID}
    {"event": "finished", "done": N, "failed": N, "skipped": N, "seconds": S}
Exit status: 0 when every task succeeded, 1 when any failed or was skipped, 2 on a bad plan,
3 when Ray could not be reached or its head died, 4 when this Python has no Ray, 130 when interrupted (SIGINT,
SIGTERM, or the larc that started it died; in-flight tasks cancelled).
"""

import argparse
import json
import os
import signal
import sys
import time

T0 = time.monotonic()

# Keep stdout for our JSON lines only: anything else (Ray's own prints, C++ logs) goes to stderr.
_OUT = os.fdopen(os.dup(1), "w", buffering=1)
os.dup2(2, 1)
sys.stdout = sys.stderr


def emit(**kw):
    kw["t"] = round(time.monotonic() - T0, 3)
    _OUT.write(json.dumps(kw, sort_keys=False) + "\n")
    _OUT.flush()


class ShardFailed(Exception):
    """The task's process ran and exited non-zero (or timed out): an application failure."""

    def __init__(self, task_id, exit_code, stderr_tail):
        super().__init__(task_id, exit_code, stderr_tail)
        self.task_id, self.exit_code, self.stderr_tail = task_id, exit_code, stderr_tail

    def __str__(self):
        return f"task {self.task_id}: process exited with {self.exit_code}"


def escaped(task_id):
    """A task id as one file name, as larc names its records: `%` and `/` percent-encoded."""
    return task_id.replace("%", "%25").replace("/", "%2F")


def run_subprocess(task_id, argv, cwd, env, timeout, attempts_dir):
    """Body of one Ray task (runs on a worker, on any node)."""
    import ctypes
    import subprocess

    import ray

    ctx = ray.get_runtime_context()
    node_id = ctx.get_node_id()
    attempts = None
    if attempts_dir:
        # One marker per attempt on the shared filesystem: counts retries, names the nodes.
        d = os.path.join(attempts_dir, escaped(task_id))
        os.makedirs(d, exist_ok=True)
        with open(os.path.join(d, f"{time.time_ns()}-{os.getpid()}"), "w") as f:
            json.dump({"node": node_id, "pid": os.getpid()}, f)
        attempts = len(os.listdir(d))

    def die_with_worker():
        # If the worker dies (node killed, task cancelled with force), so does the child.
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG

    full_env = dict(os.environ)
    full_env.update(env or {})
    t = time.monotonic()
    try:
        p = subprocess.run(argv, cwd=cwd, env=full_env, stdin=subprocess.DEVNULL,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           preexec_fn=die_with_worker, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        raise ShardFailed(task_id, "timeout", (e.stderr or b"")[-2000:].decode("utf-8", "replace"))
    except OSError as e:  # e.g. binary not found
        raise ShardFailed(task_id, None, str(e))
    if p.returncode != 0:
        raise ShardFailed(task_id, p.returncode, p.stderr[-2000:].decode("utf-8", "replace"))
    return {"node": node_id, "pid": os.getpid(), "attempts": attempts,
            "seconds": round(time.monotonic() - t, 3),
            "stdout": p.stdout[-2000:].decode("utf-8", "replace")}


def split_address(address):
    host, _, port = address.rpartition(":")
    return host.strip("[]"), int(port)


def probe_gcs(address, timeout=5.0):
    """Why `address` is not a Ray head's GCS port, or None. The GCS is a gRPC server: it
    answers an HTTP/2 connection preface with a SETTINGS frame at once."""
    import socket
    try:
        host, port = split_address(address)
    except ValueError:
        return f"--address {address}: expected HOST:PORT (the head's GCS port, 6379 by default)"
    try:
        conn = socket.create_connection((host, port), timeout=timeout)
    except OSError as e:
        return f"cannot reach Ray at {address}: {e}"
    if os.environ.get("RAY_USE_TLS", "0") not in ("", "0"):
        conn.close()  # a TLS GCS does not speak plain HTTP/2; ray.init will tell
        return None
    try:
        conn.sendall(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00")
        reply = b""
        while len(reply) < 9:
            chunk = conn.recv(9 - len(reply))
            if not chunk:
                break
            reply += chunk
    except socket.timeout:
        return (f"{address} accepts connections but is not a Ray head: it sent nothing within "
                f"{timeout:.0f} s of a gRPC greeting (give the head's GCS address, HOST:PORT of "
                f"`ray start --head --port=PORT`)")
    except OSError as e:
        return f"{address}: the connection failed during a gRPC greeting: {e}"
    finally:
        conn.close()
    if len(reply) < 4 or reply[3] != 0x04:
        shown = reply[:9].decode("ascii", "replace") if reply else "nothing"
        return (f"{address} is not a Ray head: it answered a gRPC greeting with {shown!r} "
                f"(give the head's GCS address, HOST:PORT of `ray start --head --port=PORT`)")
    return None


def gcs_alive(address, timeout=2.0):
    """Whether the GCS still accepts connections (the head has not died)."""
    import socket
    try:
        host, port = split_address(address)
        socket.create_connection((host, port), timeout=timeout).close()
        return True
    except (OSError, ValueError):
        return False


def load_plan(path):
    with open(path) as f:
        plan = json.load(f)
    tasks = {}
    for t in plan["tasks"]:
        if t["id"] in tasks:
            raise ValueError(f"duplicate task id {t['id']!r}")
        if not isinstance(t.get("argv"), list) or not t["argv"]:
            raise ValueError(f"task {t['id']!r}: argv must be a non-empty list")
        tasks[t["id"]] = t
    for t in tasks.values():
        for d in t.get("deps", []):
            if d not in tasks:
                raise ValueError(f"task {t['id']!r} depends on unknown {d!r}")
    # Cycle check (Kahn).
    indeg = {i: len(t.get("deps", [])) for i, t in tasks.items()}
    users = {i: [] for i in tasks}
    for i, t in tasks.items():
        for d in t.get("deps", []):
            users[d].append(i)
    ready = [i for i, n in indeg.items() if n == 0]
    seen = 0
    while ready:
        i = ready.pop()
        seen += 1
        for u in users[i]:
            indeg[u] -= 1
            if indeg[u] == 0:
                ready.append(u)
    if seen != len(tasks):
        raise ValueError("the plan's dependencies have a cycle")
    return plan, tasks, users


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("plan")
    ap.add_argument("--address", help="Ray cluster (host:port); none: start a local one")
    ap.add_argument("--num-cpus", type=int, help="local cluster only")
    ap.add_argument("--temp-dir", help="local cluster only: Ray's temp/log root")
    ap.add_argument("--max-retries", type=int, default=3,
                    help="retries after a system failure (worker or node died)")
    ap.add_argument("--retry-failed", type=int, default=0,
                    help="also retry a task whose process exited non-zero, up to max-retries")
    ap.add_argument("--strategy", default="SPREAD", choices=["SPREAD", "DEFAULT"])
    ap.add_argument("--max-in-flight", type=int, default=0, help="0: no limit")
    a = ap.parse_args()

    try:
        plan, tasks, users = load_plan(a.plan)
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
        emit(event="error", error=f"bad plan: {e}")
        return 2

    try:
        import ray
        from ray.exceptions import RayTaskError, RayError, TaskCancelledError
    except ImportError as e:
        emit(event="error", error=f"Ray is not installed for {sys.executable}: {e}")
        return 4

    if a.address and not a.address.startswith("ray://") and a.address != "auto":
        # ray.init() retries an unreachable GCS for minutes, and waits as long on a listener
        # that is not Ray: fail fast instead, saying which.
        problem = probe_gcs(a.address)
        if problem:
            emit(event="error", error=problem)
            return 3
    emit(event="connecting", address=a.address or "a local cluster")

    init_kw = dict(log_to_driver=False, configure_logging=True, logging_level="warning")
    if a.address:
        init_kw["address"] = a.address
    else:
        init_kw.update(include_dashboard=False, num_cpus=a.num_cpus)
        if a.temp_dir:
            # Keep it short: Ray's Unix sockets live under it (AF_UNIX paths <= 107 bytes).
            init_kw["_temp_dir"] = a.temp_dir
        if not os.environ.get("RAY_AUTH_TOKEN_PATH"):
            # A local cluster still needs a token; without one Ray writes ~/.ray/auth_token.
            import secrets
            import tempfile
            if a.temp_dir:
                os.makedirs(a.temp_dir, exist_ok=True)
            fd, path = tempfile.mkstemp(prefix="larc-ray-token-", dir=a.temp_dir)
            os.write(fd, secrets.token_hex(32).encode())
            os.close(fd)
            os.environ["RAY_AUTH_TOKEN_PATH"] = path
    try:
        ray.init(**init_kw)
    except Exception as e:  # ConnectionError, auth errors, ...
        emit(event="error", error=f"cannot reach Ray: {type(e).__name__}: {e}")
        return 3

    attempts_dir = os.path.join(plan["state"], "attempts") if plan.get("state") else None
    remote = ray.remote(run_subprocess)
    nodes = [n["NodeID"] for n in ray.nodes() if n["Alive"]]
    try:
        gcs = ray.get_runtime_context().gcs_address
    except Exception:  # an older Ray: the head is not watched
        gcs = None
    emit(event="start", tasks=len(tasks), nodes=nodes, gcs=gcs,
         init_seconds=round(time.monotonic() - T0, 3))

    pending_deps = {i: set(t.get("deps", [])) for i, t in tasks.items()}
    ready = [i for i in tasks if not pending_deps[i]]  # plan order
    in_flight = {}  # ObjectRef -> task id
    done, failed, skipped = set(), set(), set()

    interrupted = []

    def on_signal(signum, _frame):
        interrupted.append(signum)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # larc waits for this driver; if larc dies (killed), nobody would collect the results.
    parent = os.getppid()

    def submit(i):
        t = tasks[i]
        opts = dict(num_cpus=t.get("num_cpus", 1), max_retries=a.max_retries,
                    name=i, scheduling_strategy=a.strategy)
        if a.retry_failed:
            opts["retry_exceptions"] = [ShardFailed]
            opts["max_retries"] = max(a.max_retries, a.retry_failed)
        else:
            opts["retry_exceptions"] = False
        if t.get("resources"):
            opts["resources"] = t["resources"]
        ref = remote.options(**opts).remote(i, t["argv"], t.get("cwd"), t.get("env"),
                                            t.get("timeout"), attempts_dir)
        in_flight[ref] = i
        emit(event="submitted", task=i)

    def attempts_of(i):
        if not attempts_dir:
            return None
        try:
            return len(os.listdir(os.path.join(attempts_dir, escaped(i))))
        except OSError:
            return 0

    def skip_users(i):
        stack = [i]
        while stack:
            j = stack.pop()
            for u in users[j]:
                if u not in skipped:
                    skipped.add(u)
                    emit(event="skipped", task=u, because=j)
                    stack.append(u)

    # A head that dies takes the GCS with it; Ray's own clients notice only after a minute of
    # reconnecting (and then exit with the cause in their logs). The driver checks the GCS port
    # every few seconds and ends the run at once, saying so.
    last_check, unreachable = time.monotonic(), 0
    while ready or in_flight:
        if gcs and time.monotonic() - last_check >= 2.0:
            last_check = time.monotonic()
            unreachable = 0 if gcs_alive(gcs) else unreachable + 1
            if unreachable >= 3:
                emit(event="error",
                     error=(f"the Ray head at {gcs} stopped answering while {len(in_flight)} "
                            f"task(s) ran (its GCS refuses connections: the head died or was "
                            f"stopped); the finished tasks are kept, and a rerun on a running "
                            f"cluster resumes from them"))
                return 3
        if os.getppid() != parent:
            interrupted.append("parent exited")
        if interrupted:
            for ref in in_flight:
                ray.cancel(ref, force=True)
            emit(event="interrupted", signal=interrupted[0], cancelled=sorted(in_flight.values()))
            return 130
        while ready and (not a.max_in_flight or len(in_flight) < a.max_in_flight):
            submit(ready.pop(0))
        finished, _ = ray.wait(list(in_flight), num_returns=1, timeout=0.5)
        for ref in finished:
            i = in_flight.pop(ref)
            try:
                r = ray.get(ref)
            except RayTaskError as e:
                cause = e.cause if isinstance(getattr(e, "cause", None), BaseException) else e
                if isinstance(cause, ShardFailed):
                    emit(event="failed", task=i, error=str(cause), exit_code=cause.exit_code,
                         stderr=cause.stderr_tail, attempts=attempts_of(i))
                else:
                    emit(event="failed", task=i, error=f"{type(cause).__name__}: {cause}",
                         exit_code=None, attempts=attempts_of(i))
                failed.add(i)
                skip_users(i)
                continue
            except (RayError, TaskCancelledError) as e:  # retries exhausted on system failures
                emit(event="failed", task=i, error=f"{type(e).__name__}: {e}", exit_code=None,
                     attempts=attempts_of(i))
                failed.add(i)
                skip_users(i)
                continue
            done.add(i)
            emit(event="done", task=i, node=r["node"], attempts=r["attempts"],
                 seconds=r["seconds"], stdout=r["stdout"])
            for u in users[i]:
                pending_deps[u].discard(i)
                if not pending_deps[u] and u not in skipped:
                    ready.append(u)

    emit(event="finished", done=len(done), failed=len(failed), skipped=len(skipped),
         seconds=round(time.monotonic() - T0, 3))
    return 0 if len(done) == len(tasks) else 1


if __name__ == "__main__":
    sys.exit(main())
