"""Episodes in worker processes that can be killed: runaway work, memory bombs and crashes become rows.

Why processes: a generated program can keep the interpreter busy inside one C call (``str()`` of
a deeply aliased list) where no Python-level timeout fires, grow memory without bound, or crash
the simulator; only a separate process can be stopped from outside. Each worker (``spawn``ed: a
fresh interpreter, nothing inherited from the parent's torch / OpenGL state) builds the agent
once, then runs one episode per message. The parent hands out episodes, watches every busy
worker about five times a second and kills it (SIGKILL) when the episode passes its limits:

- wall clock (``eval.limits.wall_s``)  -> outcome ``timeout``;
- CPU seconds of the episode (``cpu_s``, from ``/proc/<pid>/stat``) or resident memory
  (``memory_mb``, ``VmRSS``)              -> outcome ``budget_exceeded``;
- the worker dying on its own (a segfault, ``os._exit``) -> outcome ``crashed`` (exit status / signal).

A killed or dead worker is replaced and the run goes on, so no episode takes longer than its
limit plus the polling interval and the kill. Results come back with their position in the
selection, so the rows are the same, in the same order, whatever the number of workers.

Example:
    >>> from pipelines.config import compose
    >>> from omegaconf import OmegaConf
    >>> cfg = compose(["eval.tasks=[rotate]", "eval.levels=[L1]", "eval.keyframes=0"])
    >>> pool = EpisodePool(OmegaConf.to_container(cfg), workers=1, limits=Limits(wall_s=60))
    >>> rows = {}
    >>> pool.run([(0, "rotate", "L1", 100000)], lambda k, row: rows.update({k: row}))
    >>> rows[0]["outcome"]
    'success'
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any

log = logging.getLogger("pipelines.evaluate")

Item = tuple[int, str, str, int]  # (position in the selection, task, level, seed)
POLL_S = 0.2


@dataclass(frozen=True)
class Limits:
    """Per-episode limits of a worker (None = no limit of that kind)."""

    wall_s: float = 300.0
    cpu_s: float | None = None
    memory_mb: int | None = None

    def __post_init__(self) -> None:
        for name in ("wall_s", "cpu_s", "memory_mb"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int | float) or v <= 0):
                raise ValueError(f"eval.limits.{name} must be a positive number or null, got {v!r}")


def _proc_cpu_s(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _proc_rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
    except (OSError, ValueError):
        return None
    return None


def _worker_main(conn, cfg_container: dict) -> None:
    """A worker: build the agent and the suite once, then run episodes until told to stop."""
    # one thread per worker: the pool is the parallelism (and the OpenMP wait policy stays default)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        from omegaconf import OmegaConf

        from pipelines.agents import make_agent
        from pipelines.config import world_config
        from pipelines.evaluation.episode import run_episode_row
        from pipelines.tasks.suite import suite_of

        cfg = OmegaConf.create(cfg_container)
        agent = make_agent(cfg.agent)
        suite, wcfg = suite_of(cfg), world_config(cfg)
        ev = OmegaConf.to_container(cfg.eval)
    except Exception:  # noqa: BLE001 - the parent reports it and stops
        conn.send(("error", traceback.format_exc()))
        return
    conn.send(("ready", None))
    envs: dict = {}
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            break
        if msg is None:
            break
        k, task, level, seed = msg
        row = run_episode_row(suite, wcfg, ev, agent, envs, task, level, seed, ev.get("out_root"))
        conn.send(("row", (k, row)))
    for env in envs.values():
        env.close()


@contextmanager
def pinned_hash_seed():
    """``PYTHONHASHSEED`` pinned (:data:`pipelines.config.HASH_SEED`) while a worker is spawned, so its
    interpreter iterates a set of strings in one order whoever started the pool (a test, a notebook, a
    stage). A generated or codebase program that breaks a tie by set order (``max(set(xs), key=xs.count)``)
    then acts the same in every run: without it one vima episode went success / failure between runs."""
    from pipelines.config import HASH_SEED

    old = os.environ.get("PYTHONHASHSEED")
    os.environ["PYTHONHASHSEED"] = HASH_SEED
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("PYTHONHASHSEED", None)
        else:
            os.environ["PYTHONHASHSEED"] = old


class _Worker:
    def __init__(self, ctx, cfg_container: dict):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker_main, args=(child, cfg_container), daemon=True)
        with pinned_hash_seed():
            self.proc.start()
        child.close()
        self.ready = False
        self.item: Item | None = None
        self.t0 = 0.0
        self.cpu0 = 0.0

    def assign(self, item: Item) -> None:
        self.item, self.t0 = item, time.monotonic()
        self.cpu0 = _proc_cpu_s(self.proc.pid) or 0.0
        self.conn.send(item)

    def kill(self) -> None:
        if self.proc.is_alive():
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.join(5)
        self.conn.close()


class EpisodePool:
    """Runs episodes in ``workers`` killable processes (see the module docstring)."""

    def __init__(self, cfg_container: dict, workers: int, limits: Limits, describe: Callable | None = None):
        if not isinstance(workers, int) or workers < 1:
            raise ValueError(f"eval.workers must be a positive integer for a pool, got {workers!r}")
        self.cfg, self.n, self.limits = cfg_container, workers, limits
        self.describe = describe  # (task, level, seed) -> {"horizon", "prompt"} for rows of killed episodes
        self.ctx = mp.get_context("spawn")

    def _failed_row(self, item: Item, outcome: str, reason: str, elapsed: float) -> dict[str, Any]:
        from pipelines.evaluation.episode import new_row

        _, task, level, seed = item
        row = new_row(self.cfg["suite"]["name"], task, level, seed, self.cfg["agent"]["name"])
        row.update(outcome=outcome, reason=reason, wall_time_s=elapsed)
        if self.describe is not None:
            row.update(self.describe(task, level, seed))
        return row

    def _check(self, w: _Worker) -> tuple[str, str] | None:
        """(outcome, reason) when the busy worker ``w`` must be stopped, else None."""
        lim, pid = self.limits, w.proc.pid
        elapsed = time.monotonic() - w.t0
        if not w.proc.is_alive():
            code = w.proc.exitcode
            how = f"killed by signal {signal.Signals(-code).name}" if code is not None and code < 0 else \
                f"exited with status {code}"
            return "crashed", f"crash: the episode's worker process {how}"
        if elapsed > lim.wall_s:
            return "timeout", f"timeout: the episode ran past its wall-clock limit of {lim.wall_s:g} s (killed)"
        if lim.cpu_s is not None:
            cpu = _proc_cpu_s(pid)
            if cpu is not None and cpu - w.cpu0 > lim.cpu_s:
                return "budget_exceeded", (f"budget_exceeded: {cpu - w.cpu0:.1f} CPU s, over the limit of "
                                           f"{lim.cpu_s:g} s")
        if lim.memory_mb is not None:
            rss = _proc_rss_mb(pid)
            if rss is not None and rss > lim.memory_mb:
                return "budget_exceeded", (f"budget_exceeded: {rss:.0f} MB resident, over the memory limit of "
                                           f"{lim.memory_mb} MB")
        return None

    def run(self, items: Sequence[Item], on_row: Callable[[int, dict], None],
            progress: Callable[[], None] | None = None) -> None:
        """Run every item; ``on_row(position, row)`` is called as each episode finishes."""
        pending = deque(items)
        workers = [_Worker(self.ctx, self.cfg) for _ in range(min(self.n, len(pending)))]
        try:
            while pending or any(w.item is not None for w in workers):
                for w in workers:
                    if w.ready and w.item is None and pending:
                        w.assign(pending.popleft())
                conns = [w.conn for w in workers]
                for conn in wait(conns, timeout=POLL_S):
                    w = next(x for x in workers if x.conn is conn)
                    try:
                        kind, payload = conn.recv()
                    except (EOFError, OSError):
                        continue  # it died: _check below turns that into a row
                    if kind == "error":
                        raise RuntimeError(f"an evaluation worker could not start:\n{payload}")
                    if kind == "ready":
                        w.ready = True
                    elif kind == "row":
                        k, row = payload
                        w.item = None
                        on_row(k, row)
                        if progress is not None:
                            progress()
                for idx, w in enumerate(workers):
                    if w.item is None:
                        if not w.ready and not w.proc.is_alive():
                            raise RuntimeError(f"an evaluation worker exited during start-up "
                                               f"(status {w.proc.exitcode})")
                        continue
                    stop = self._check(w)
                    if stop is None:
                        continue
                    outcome, reason = stop
                    item, elapsed = w.item, time.monotonic() - w.t0
                    w.kill()
                    log.warning("episode %s/%s/%s: %s", item[1], item[2], item[3], reason)
                    on_row(item[0], self._failed_row(item, outcome, reason, elapsed))
                    if progress is not None:
                        progress()
                    workers[idx] = _Worker(self.ctx, self.cfg)  # a fresh one takes its place
        finally:
            for w in workers:
                try:
                    if w.proc.is_alive():
                        w.conn.send(None)
                except (OSError, BrokenPipeError):
                    pass
            for w in workers:
                w.proc.join(2)
                if w.proc.is_alive():
                    w.kill()
