"""Replay worker processes: each rebuilds the augmentation env from its spec and replays scenes.

:class:`ReplayPool` starts ``workers`` processes (``spawn``: a fresh interpreter, so each gets
its own PyBullet client), hands them ``(attempt, scene_seed)`` jobs and yields the results in
job order, whatever order the workers finish in. A worker rebuilds its env with the public
``gym.make(env_spec)``; the spec is the augmentation wrapper's own (gymnasium records the
wrapper's and the env's constructor arguments in it).

Unlike ``multiprocessing.Pool``, a worker that dies is never restarted: the pool raises
:class:`ReplayWorkerError` with one line saying what happened and how to fix it. The usual cause
is a script without an ``if __name__ == "__main__":`` guard: ``spawn`` re-imports the main
script in every worker, the script calls ``generate(workers=2)`` again, and a restarting pool
would spawn crashing workers forever.
"""

from __future__ import annotations

import collections
import multiprocessing as mp
import pickle
import signal
from collections.abc import Iterable, Iterator
from multiprocessing.connection import Connection, wait
from typing import TYPE_CHECKING, Any, NoReturn

if TYPE_CHECKING:
    from gymnasium.envs.registration import EnvSpec

__all__ = ["WORKER_NAME_PREFIX", "ReplayPool", "ReplayWorkerError", "refuse_inside_worker"]

#: name prefix of the worker processes (how a worker recognises a re-imported main script)
WORKER_NAME_PREFIX = "oneact-replay-worker-"
#: jobs handed to one worker ahead of its results (keeps it busy while the parent writes)
_JOBS_PER_WORKER = 2
#: attempts in flight or finished but not yet yielded, per worker (bounds memory when one
#: replay is slow and the others run ahead)
_LOOKAHEAD_PER_WORKER = 4
_GUARD_FIX = (
    'put the code that calls generate(workers>1) under `if __name__ == "__main__":` (every '
    "worker process re-imports your script), or use workers=1"
)


class ReplayWorkerError(RuntimeError):
    """A replay worker process failed to start or died; the message says why in one line."""


def refuse_inside_worker() -> None:
    """Exit a replay worker that is re-importing a main script which starts workers itself.

    ``spawn`` runs the main script again, as ``__mp_main__``, in every worker. A script without
    an ``if __name__ == "__main__":`` guard then reaches ``generate(workers>1)`` inside the
    worker, before the worker has started. Exiting there with one line (instead of
    multiprocessing's traceback, or changing any file) lets the parent report the fix at once.
    """
    if mp.current_process().name.startswith(WORKER_NAME_PREFIX):
        raise SystemExit(f"oneact-gym replay worker: {_GUARD_FIX}")


class ReplayPool:
    """``workers`` replay processes built from ``env_spec``; see the module docstring.

    Args:
        env_spec: a gymnasium ``EnvSpec`` whose ``gym.make`` gives an env with
            ``replay(scene_seed) -> (accepted, final_error_m, episode)`` (the spec of a
            :class:`~oneact_gym.wrappers.DemoAugmentationEnv`).
        workers: number of processes (>= 1).

    Raises:
        ReplayWorkerError: ``env_spec`` cannot be sent to a process.
    """

    def __init__(self, env_spec: EnvSpec, workers: int) -> None:
        ctx = mp.get_context("spawn")
        self._procs: list[Any] = []
        self._conns: list[Connection] = []
        self._started: list[bool] = []
        try:
            for i in range(int(workers)):
                parent_end, child_end = ctx.Pipe()
                proc = ctx.Process(
                    target=_worker_main,
                    args=(child_end, env_spec),
                    name=f"{WORKER_NAME_PREFIX}{i}",
                    daemon=True,  # never outlive the run that started them
                )
                self._procs.append(proc)
                self._conns.append(parent_end)
                self._started.append(False)
                proc.start()
                child_end.close()
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            self.close()
            raise ReplayWorkerError(
                f"the env's spec cannot be sent to worker processes ({exc}): use workers=1, or "
                "pass the env only picklable keyword arguments"
            ) from exc
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> ReplayPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def imap(self, jobs: Iterable[tuple[int, int]]) -> Iterator[tuple[int, Any]]:
        """Replay each ``(attempt, scene_seed)`` of ``jobs``; yield ``(attempt, result)`` in order.

        Jobs are drawn lazily, at most two per worker ahead of the results, so stopping the
        iteration early abandons at most that many replays.
        """
        jobs = iter(jobs)
        order: collections.deque[int] = collections.deque()  # attempts handed out, in order
        done: dict[int, Any] = {}  # finished results waiting for an earlier attempt
        load = [0] * len(self._procs)  # jobs each worker holds
        exhausted = False
        lookahead = _LOOKAHEAD_PER_WORKER * len(self._procs)
        while True:
            while not exhausted and min(load) < _JOBS_PER_WORKER and len(order) < lookahead:
                job = next(jobs, None)
                if job is None:
                    exhausted = True
                    break
                w = load.index(min(load))
                self._conns[w].send(job)
                load[w] += 1
                order.append(int(job[0]))
            while order and order[0] in done:
                attempt = order.popleft()
                yield attempt, done.pop(attempt)
            if not order:
                if exhausted:
                    return
                continue
            for w, attempt, result in self._receive():
                load[w] -= 1
                done[attempt] = result

    def _receive(self) -> list[tuple[int, int, Any]]:
        """Wait for messages; return the finished ``(worker, attempt, result)`` among them."""
        ready = set(wait([*self._conns, *(p.sentinel for p in self._procs)]))
        out = []
        for w, (conn, proc) in enumerate(zip(self._conns, self._procs, strict=True)):
            if conn not in ready and proc.sentinel not in ready:
                continue
            # drain first: a worker that reports an error and exits makes both ready
            while conn.poll():
                try:
                    msg = conn.recv()
                except (EOFError, OSError):  # the worker's end closed: it exited
                    self._died(w)
                if msg[0] == "ready":
                    self._started[w] = True
                elif msg[0] == "init-error":
                    raise ReplayWorkerError(
                        f"replay worker {w} could not build the env from its spec: {msg[1]}; "
                        "fix that, or use workers=1"
                    )
                elif msg[0] == "error":
                    raise msg[2]
                else:
                    out.append((w, msg[1], msg[2]))
            if proc.sentinel in ready:
                self._died(w)
        return out

    def _died(self, w: int) -> NoReturn:
        proc = self._procs[w]
        proc.join(timeout=5.0)
        if not self._started[w]:
            raise ReplayWorkerError(
                f"replay worker {w} exited (code {proc.exitcode}) while starting: {_GUARD_FIX}"
            )
        raise ReplayWorkerError(
            f"replay worker {w} died (exit code {proc.exitcode}) during a replay; the "
            "episodes written so far are kept: rerun the same command to resume"
        )

    def close(self) -> None:
        """Stop every worker now (a replay in progress is abandoned; idempotent)."""
        for proc in self._procs:
            if proc.is_alive():
                proc.terminate()
        for proc in self._procs:
            if proc.pid is not None:
                proc.join()
        for conn in self._conns:
            conn.close()
        self._procs, self._conns, self._started = [], [], []


def _worker_main(conn: Connection, env_spec: EnvSpec) -> None:
    """Body of one worker: build the env, then replay jobs until told to stop."""
    # Ctrl-C reaches the whole process group; the parent handles it and stops the workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        import gymnasium as gym

        from oneact_gym.tasks import load_user_tasks, register_envs

        register_envs()
        load_user_tasks()  # the parent's --import modules and task entry points
        env = gym.make(env_spec)
        replay = env.replay
    except Exception as exc:
        conn.send(("init-error", f"{type(exc).__name__}: {exc}"))
        return
    try:
        conn.send(("ready",))
        while True:
            attempt, scene_seed = conn.recv()
            try:
                result = replay(scene_seed)
            except Exception as exc:
                _send_error(conn, attempt, exc)
                return
            conn.send(("result", attempt, result))
    except (EOFError, OSError):
        return  # the parent has gone (finished, interrupted or killed): nothing to report to
    finally:
        env.close()


def _send_error(conn: Connection, attempt: int, exc: Exception) -> None:
    """Send a replay's exception to the parent, as itself where it pickles."""
    try:
        conn.send(("error", attempt, exc))
    except Exception:
        conn.send(("error", attempt, ReplayWorkerError(f"{type(exc).__name__}: {exc}")))
