"""The training loop every model of the project shares (vision tower, GCMP, captioner, reward).

:class:`Trainer` runs AdamW steps on a model with:

- fixed seeds, and data drawn by step (``batch_fn(step, rank, world)``), so a run is the same
  whatever the interruptions;
- progress (tqdm, main process only; ``PIPELINES_NO_PROGRESS=1`` silences it);
- periodic checkpoints in ``checkpoint_dir/step_NNNNNNN/``: ``model.safetensors`` (every weight of
  the unwrapped model), ``optimizer.pt``, ``scheduler.pt``, ``rng_<rank>.pt`` (python, numpy and torch
  generator states), ``trainer_state.json`` (step, elapsed time, learning curve, config fingerprint;
  written last, so its presence marks a complete checkpoint) and, for every peft model inside,
  its LoRA adapter saved apart with ``save_pretrained`` under ``adapter/<module name>/``;
- resumption after a kill: the newest complete checkpoint whose fingerprint matches is loaded
  (model, optimizer, scheduler, step, RNG, elapsed time, curve) and training goes on from there;
  a finished run is not re-run;
- an early stop on a non-finite loss, before the bad step is applied, with a message that names
  the step (``TrainResult.stopped_by == "non_finite_loss"``);
- a budget in optimizer steps, ``max_steps``: the learning-rate schedule runs over steps
  (:class:`StepSchedule`), so one commit, seed and thread count train the same weights on any
  machine (a slower machine takes longer, it does not train less). ``max_minutes`` (wall clock,
  summed over resumptions) is only a safety cap: when it binds the run is shorter than
  configured, and it says so loudly (a warning naming the step reached, ``TrainResult.cut_short``,
  ``cut_short: true`` in :meth:`TrainResult.summary`, which every stage writes to its metrics);
- a learning curve (loss, learning rate and the eval metrics vs step) as CSV and JSON, and a
  matplotlib figure, via :class:`LearningCurve`;
- ``accelerate launch`` (several processes or GPUs): it uses :class:`accelerate.Accelerator` when
  accelerate is installed, gradients are averaged across processes, and the stop decisions
  (budget, NaN) are shared so every process stops at the same step.

Example:
    >>> import tempfile, torch
    >>> model = torch.nn.Linear(2, 1)
    >>> xs = torch.randn(64, 2); ys = xs @ torch.tensor([[2.0], [-1.0]])
    >>> def batch_fn(step, rank, world):
    ...     idx = EpochSampler(64, 8, seed=0).indices(step, rank, world)
    ...     return xs[idx], ys[idx]
    >>> def loss_fn(m, b):
    ...     return torch.nn.functional.mse_loss(m(b[0]), b[1])
    >>> cfg = TrainConfig(max_steps=30, lr=0.1, warmup_steps=0, progress=False, threads=None)
    >>> res = Trainer("demo", model, cfg, loss_fn, batch_fn, checkpoint_dir=tempfile.mkdtemp()).fit()
    >>> res.stopped_by, res.step, res.curve.rows[-1]["loss"] < res.curve.rows[0]["loss"]
    ('max_steps', 30, True)
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import math
import os
import random
import shutil
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

log = logging.getLogger("pipelines.models.training")

STATE_FILE = "trainer_state.json"


# ------------------------------------------------------------------------------ seeds and data order
def set_seed(seed: int) -> None:
    """Seed python, numpy and torch (every device) with ``seed``."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def fingerprint(obj: Any) -> str:
    """A short stable hash of a JSON-able object (a config): checkpoints of other configs are ignored."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class EpochSampler:
    """Which examples step ``step`` uses: epochs of a seeded permutation, split across processes.

    The order depends only on (seed, step, rank, world), never on how many times training was
    interrupted, so a resumed run sees the same batches as an uninterrupted one.

    >>> s = EpochSampler(10, 4, seed=1)
    >>> [len(s.indices(k)) for k in range(3)], sorted(np.concatenate([s.indices(0), s.indices(1)]).tolist())[:3]
    ([4, 4, 4], [0, 1, 2])
    """

    n: int            # examples in the dataset
    batch_size: int   # examples per process per step
    seed: int = 0

    def indices(self, step: int, rank: int = 0, world: int = 1) -> np.ndarray:
        if self.n < 1:
            raise ValueError("EpochSampler: the dataset is empty")
        start = (step * world + rank) * self.batch_size
        pos = np.arange(start, start + self.batch_size)
        epochs = pos // self.n
        out = np.empty(self.batch_size, dtype=np.int64)
        for e in np.unique(epochs):
            perm = np.random.default_rng([self.seed, int(e)]).permutation(self.n)
            sel = epochs == e
            out[sel] = perm[pos[sel] % self.n]
        return out


# ------------------------------------------------------------------------------ config and results
@dataclass
class TrainConfig:
    """Hyper-parameters and budgets of one training run (one knob per field)."""

    max_steps: int = 1000                # optimizer steps (the cosine schedule spans these)
    max_minutes: float | None = None     # safety cap (wall clock, over all resumptions); None = none.
    #                                      When it binds the run is cut short, loudly (TrainResult.cut_short)
    batch_size: int = 16                 # examples per process per step
    lr: float = 1e-3                     # peak learning rate (param groups may scale it: "lr_scale")
    weight_decay: float = 0.01           # AdamW weight decay (groups may override)
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 50               # linear warm-up from 0
    schedule: str = "cosine"             # cosine | linear | constant (after warm-up)
    min_lr_ratio: float = 0.05           # cosine / linear end at lr * min_lr_ratio
    grad_clip: float | None = 1.0        # max global gradient norm; None = off
    seed: int = 0                        # seeds python / numpy / torch at the start
    log_every: int = 10                  # steps between learning-curve rows
    eval_every: int = 0                  # steps between eval_fn calls (0 = only at the end)
    checkpoint_every: int = 200          # steps between checkpoints (0 = only the final one)
    keep_checkpoints: int = 2            # newest checkpoints kept on disk
    resume: bool = True                  # resume from the newest matching checkpoint
    progress: bool = True                # tqdm bar (main process)
    threads: int | None = 2              # torch.set_num_threads (None = leave as is)

    def __post_init__(self) -> None:
        self.betas = tuple(self.betas)  # type: ignore[assignment]
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.max_minutes is not None and self.max_minutes <= 0:
            raise ValueError(f"max_minutes must be > 0 or None, got {self.max_minutes}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.schedule not in ("cosine", "linear", "constant"):
            raise ValueError(f"schedule must be cosine, linear or constant, got {self.schedule!r}")
        if self.lr <= 0 or self.warmup_steps < 0 or self.log_every < 1:
            raise ValueError("lr must be > 0, warmup_steps >= 0, log_every >= 1")

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, **overrides: Any) -> TrainConfig:
        """From a config mapping; unknown keys fail naming the valid ones."""
        d = {**(dict(d) if d else {}), **overrides}
        valid = {f.name for f in fields(cls)}
        bad = sorted(set(d) - valid)
        if bad:
            raise ValueError(f"unknown training keys {bad}; valid: {sorted(valid)}")
        for f in fields(cls):  # "5e-4" from a command line is a YAML string (1.1 floats need a dot)
            v = d.get(f.name)
            kind = str(f.type)
            if isinstance(v, str) and ("float" in kind or kind.startswith("int")):
                try:
                    d[f.name] = float(v) if "float" in kind else int(v)
                except ValueError:
                    raise ValueError(f"training key {f.name} must be a number, got {v!r}") from None
        return cls(**d)


@dataclass
class TrainResult:
    """How a run ended: ``stopped_by`` is max_steps / max_minutes / non_finite_loss; ``resumed`` is
    true when an already finished run was loaded instead of trained (``stopped_by`` is then how that
    run stopped, so a run the clock cut short stays ``cut_short`` on every later load); ``message``
    says it in words."""

    step: int
    stopped_by: str
    message: str
    elapsed_s: float
    curve: LearningCurve
    checkpoint: Path | None = None
    samples: int = 0
    resumed: bool = False

    @property
    def ok(self) -> bool:
        return self.stopped_by != "non_finite_loss"

    @property
    def cut_short(self) -> bool:
        """The safety cap (``max_minutes``) stopped the run before ``max_steps``: its weights are of a
        shorter run than configured, and every figure computed from them must say so."""
        return self.stopped_by == "max_minutes"

    def summary(self, config: TrainConfig, world: int = 1) -> dict[str, Any]:
        """What a stage writes to its metrics about this run: steps reached of the budget, how it
        stopped (``cut_short`` true when the clock cut it), minutes and training throughput."""
        minutes = self.elapsed_s / 60
        return {"steps": int(self.step), "max_steps": int(config.max_steps), "stopped_by": self.stopped_by,
                "cut_short": self.cut_short, "resumed": self.resumed, "minutes": round(minutes, 2),
                "samples_per_s": round(self.step * config.batch_size * world / self.elapsed_s, 2) if self.elapsed_s else None,
                "threads": config.threads, "world": int(world)}


class NonFiniteLossError(RuntimeError):
    """Raised by stages that cannot go on after a NaN / inf loss (the message names the step)."""


# ------------------------------------------------------------------------------ learning curve
@dataclass
class LearningCurve:
    """Rows of {step, phase, time_s, metric: value ...}; saved as CSV + JSON and drawn as a PNG."""

    rows: list[dict[str, Any]] = field(default_factory=list)

    def add(self, step: int, phase: str = "train", **metrics: float) -> None:
        self.rows.append({"step": int(step), "phase": phase,
                          **{k: (round(float(v), 6) if isinstance(v, int | float) else v) for k, v in metrics.items()}})

    def extend(self, other: LearningCurve) -> None:
        self.rows.extend(other.rows)

    def keys(self) -> list[str]:
        out: dict[str, None] = {}
        for r in self.rows:
            out.update(dict.fromkeys(r))
        return list(out)

    def save(self, csv_path: str | Path | None = None, json_path: str | Path | None = None) -> None:
        """Write the rows as CSV (one column per metric; blanks where a row lacks it) and/or JSON."""
        if csv_path is not None:
            p = Path(csv_path)
            p.parent.mkdir(parents=True, exist_ok=True)
            with p.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=self.keys())
                w.writeheader()
                w.writerows(self.rows)
        if json_path is not None:
            p = Path(json_path)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(self.rows, indent=0) + "\n")

    def save_split(self, prefix: str | Path) -> tuple[Path, Path]:
        """``<prefix>_train.csv`` (rows with a training loss) and ``<prefix>_eval.csv`` (eval rows), each
        with no blank cells: the form ``dvc plots`` reads."""
        out = []
        for suffix, keep in (("_train", lambda r: "loss" in r), ("_eval", lambda r: "loss" not in r)):
            rows = [r for r in self.rows if keep(r)]
            p = Path(f"{prefix}{suffix}.csv")
            p.parent.mkdir(parents=True, exist_ok=True)
            keys = list(dict.fromkeys(k for r in rows for k in r)) or ["step", "phase"]
            with p.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=keys, restval="")
                w.writeheader()
                w.writerows(rows)
            out.append(p)
        return out[0], out[1]

    @classmethod
    def load_json(cls, path: str | Path) -> LearningCurve:
        return cls(list(json.loads(Path(path).read_text())))

    def plot(self, path: str | Path, title: str, metrics: Sequence[str] | None = None) -> Path:
        """Training loss (left) and eval metrics (right) vs step, one colour per phase."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        skip = {"step", "phase", "time_s", "cpu_s", "loss", "lr", "samples"}
        if not metrics:  # eval metrics: the keys of rows without a training loss
            metrics = list(dict.fromkeys(k for r in self.rows if "loss" not in r for k in r if k not in skip))
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        phases = list(dict.fromkeys(r["phase"] for r in self.rows))
        for ph in phases:
            pts = [(r["step"], r["loss"]) for r in self.rows if r["phase"] == ph and _num(r.get("loss"))]
            if pts:
                axes[0].plot(*zip(*pts, strict=True), label=ph)
        axes[0].set_xlabel("step")
        axes[0].set_ylabel("training loss")
        axes[0].set_yscale("log")
        axes[0].legend()
        axes[0].grid(alpha=0.3)
        for m in metrics:
            pts = [(r["step"], r[m]) for r in self.rows if _num(r.get(m))]
            if pts:
                axes[1].plot(*zip(*pts, strict=True), marker="o", ms=3, label=m)
        axes[1].set_xlabel("step")
        axes[1].set_ylabel("eval metric")
        axes[1].grid(alpha=0.3)
        if metrics:
            axes[1].legend(fontsize=7)
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(p, dpi=110)
        plt.close(fig)
        return p


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and math.isfinite(v)


# ------------------------------------------------------------------------------ the loop
def _accelerator(cpu: bool | None = None):
    """An :class:`accelerate.Accelerator` (None when accelerate is not installed)."""
    try:
        from accelerate import Accelerator
        from accelerate.utils import DistributedDataParallelKwargs
    except ImportError:  # pragma: no cover - accelerate is a dependency here
        return None
    # parameters that some batches do not reach (e.g. a pointer head on text answers) must not hang DDP
    kw = [DistributedDataParallelKwargs(find_unused_parameters=True)]
    if cpu is None:  # without a GPU, say so: else processes started by torchrun are not seen as one group
        cpu = not torch.cuda.is_available()
    return Accelerator(cpu=bool(cpu), kwargs_handlers=kw)


class StepSchedule:
    """Learning rate: linear warm-up over ``warmup_steps``, then cosine / linear / constant decay over
    the optimizer steps, ``step / max_steps``. It depends on nothing but the step count, so the
    schedule (and with fixed seeds and thread count, the run) is the same on any machine; the
    wall-clock cap never bends it (a run cut by the clock ends mid-schedule, and says so).

    >>> opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    >>> s = StepSchedule(opt, TrainConfig(max_steps=10, warmup_steps=2, schedule="linear", min_lr_ratio=0.0))
    >>> [round(s.step(k / 10) or s.get_last_lr()[0], 2) for k in range(1, 11)]
    [1.0, 1.0, 0.88, 0.75, 0.62, 0.5, 0.38, 0.25, 0.13, 0.0]
    """

    def __init__(self, optimizer: torch.optim.Optimizer, config: TrainConfig):
        self.optimizer, self.config = optimizer, config
        self.base = [float(g["lr"]) for g in optimizer.param_groups]
        self.step_count = 0
        self.progress = 0.0
        self._apply()

    def multiplier(self) -> float:
        c, k = self.config, self.step_count
        if c.warmup_steps and k < c.warmup_steps:
            return (k + 1) / c.warmup_steps
        if c.schedule == "constant":
            return 1.0
        pw = min(c.warmup_steps / c.max_steps, 0.999)
        t = min(1.0, max(0.0, (self.progress - pw) / (1 - pw)))
        lo = c.min_lr_ratio
        if c.schedule == "linear":
            return lo + (1 - lo) * (1 - t)
        return lo + (1 - lo) * 0.5 * (1 + math.cos(math.pi * t))

    def _apply(self) -> None:
        m = self.multiplier()
        for g, base in zip(self.optimizer.param_groups, self.base, strict=True):
            g["lr"] = base * m

    def step(self, progress: float) -> None:
        """Called after each optimizer step with the progress reached (``step / max_steps``)."""
        self.step_count += 1
        self.progress = max(self.progress, float(progress))
        self._apply()

    def get_last_lr(self) -> list[float]:
        return [float(g["lr"]) for g in self.optimizer.param_groups]

    def state_dict(self) -> dict[str, Any]:
        return {"step_count": self.step_count, "progress": self.progress, "base": self.base}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.step_count, self.progress = int(state["step_count"]), float(state["progress"])
        self.base = [float(b) for b in state["base"]]
        self._apply()


class Trainer:
    """Runs one training phase of ``model`` (see the module docstring).

    Args:
        name: model name (messages, figure titles).
        model: the module; only parameters with ``requires_grad`` are optimised.
        config: :class:`TrainConfig`.
        loss_fn: ``loss_fn(model, batch) -> loss`` or ``(loss, {metric: float})``.
        batch_fn: ``batch_fn(step, rank, world) -> batch`` (deterministic in its arguments).
        param_groups: optional ``[{"params": [...], "lr_scale": 0.1, "weight_decay": 0.0}, ...]``;
            default: every trainable parameter, no decay on biases and norms.
        eval_fn: ``eval_fn(model, step) -> {metric: float}`` on the main process, every
            ``eval_every`` steps and at the end (rows of the learning curve).
        checkpoint_dir: where checkpoints go (None: none are written, no resumption).
        phase: label of this phase in the learning curve (e.g. "simple", "lora").
        step_offset: added to the step in curve rows (phases of one model share one x axis).
        fingerprint: identifies the config; checkpoints with another fingerprint are not resumed.
        accelerator: an Accelerator to use; default: a new one when accelerate is installed.
        use_accelerate: False forces the plain single-process loop.
    """

    def __init__(self, name: str, model: torch.nn.Module, config: TrainConfig,
                 loss_fn: Callable[[torch.nn.Module, Any], Any],
                 batch_fn: Callable[[int, int, int], Any],
                 param_groups: list[dict[str, Any]] | None = None,
                 eval_fn: Callable[[torch.nn.Module, int], dict[str, float]] | None = None,
                 checkpoint_dir: str | Path | None = None, phase: str = "train", step_offset: int = 0,
                 fingerprint: str = "", accelerator: Any = None, use_accelerate: bool = True):
        self.name, self.config, self.loss_fn, self.batch_fn, self.eval_fn = name, config, loss_fn, batch_fn, eval_fn
        self.phase, self.step_offset, self.fingerprint = phase, int(step_offset), fingerprint
        self.checkpoint_dir = Path(checkpoint_dir) if checkpoint_dir else None
        if config.threads:
            torch.set_num_threads(int(config.threads))
        set_seed(config.seed)
        self.accelerator = accelerator if accelerator is not None else (_accelerator() if use_accelerate else None)
        acc = self.accelerator
        self.rank = acc.process_index if acc else 0
        self.world = acc.num_processes if acc else 1
        self.is_main = acc.is_main_process if acc else True
        groups = param_groups if param_groups is not None else default_param_groups(model, config.weight_decay)
        opt_groups = []
        for g in groups:
            params = [p for p in g["params"] if p.requires_grad]
            if params:
                opt_groups.append({"params": params, "lr": config.lr * float(g.get("lr_scale", 1.0)),
                                   "weight_decay": float(g.get("weight_decay", config.weight_decay))})
        if not opt_groups:
            raise ValueError(f"{name}: no trainable parameters (every requires_grad is False)")
        self.optimizer = torch.optim.AdamW(opt_groups, lr=config.lr, betas=config.betas)
        if acc:
            self.model, self.optimizer = acc.prepare(model, self.optimizer)
        else:
            self.model = model
        # not handed to accelerate: its wrapper steps a scheduler once per process
        self.scheduler = StepSchedule(self.optimizer, config)
        self.curve = LearningCurve()
        self.step = 0
        self.elapsed_s = 0.0
        self.finished = False
        self.stopped_by = ""

    # -- helpers
    @property
    def unwrapped(self) -> torch.nn.Module:
        return self.accelerator.unwrap_model(self.model) if self.accelerator else self.model

    def _any(self, flag: bool) -> bool:
        """True on every process when it is True on any (stop decisions are taken together)."""
        if self.world == 1:
            return flag
        t = torch.tensor([1.0 if flag else 0.0], device=self.accelerator.device)
        return bool(self.accelerator.reduce(t, "max").item() > 0)

    def _max(self, values: Sequence[float]) -> list[float]:
        """Element-wise maximum over processes (one all-reduce)."""
        if self.world == 1:
            return [float(v) for v in values]
        t = torch.tensor(list(values), device=self.accelerator.device, dtype=torch.float64)
        return [float(v) for v in self.accelerator.reduce(t, "max").tolist()]

    def _mean(self, value: float) -> float:
        if self.world == 1:
            return value
        t = torch.tensor([value], device=self.accelerator.device, dtype=torch.float64)
        return float(self.accelerator.reduce(t, "mean").item())

    # -- checkpoints
    def checkpoints(self) -> list[Path]:
        """Complete checkpoints, oldest first."""
        if self.checkpoint_dir is None or not self.checkpoint_dir.exists():
            return []
        return sorted(p for p in self.checkpoint_dir.glob("step_*") if (p / STATE_FILE).exists())

    def own_checkpoints(self) -> list[Path]:
        """This run's complete checkpoints (its fingerprint), oldest first. Only these are pruned: another
        config's checkpoints, newer-numbered, used to survive the pruning instead of this run's own, so a
        killed run had nothing to resume from."""
        own = []
        for p in self.checkpoints():
            try:
                fp = json.loads((p / STATE_FILE).read_text()).get("fingerprint", "")
            except (OSError, json.JSONDecodeError):
                continue
            if fp == self.fingerprint:
                own.append(p)
        return own

    def save_checkpoint(self) -> Path | None:
        """Write a checkpoint of the current step (main process writes the shared files)."""
        if self.checkpoint_dir is None:
            return None
        from safetensors.torch import save_model

        final = self.checkpoint_dir / f"step_{self.step:07d}"
        tmp = self.checkpoint_dir / f".step_{self.step:07d}.tmp"
        if self.accelerator:
            self.accelerator.wait_for_everyone()
        if self.is_main:
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir(parents=True)
            model = self.unwrapped
            save_model(model, str(tmp / "model.safetensors"))
            torch.save(self.optimizer.state_dict(), tmp / "optimizer.pt")
            torch.save(self.scheduler.state_dict(), tmp / "scheduler.pt")
            save_adapters(model, tmp / "adapter")
        if self.accelerator:
            self.accelerator.wait_for_everyone()
        torch.save(_rng_state(), tmp / f"rng_{self.rank}.pt")
        if self.accelerator:
            self.accelerator.wait_for_everyone()
        if self.is_main:
            state = {"name": self.name, "step": self.step, "elapsed_s": self.elapsed_s, "finished": self.finished,
                     "stopped_by": self.stopped_by,
                     "fingerprint": self.fingerprint, "world": self.world, "curve": self.curve.rows}
            (tmp / STATE_FILE).write_text(json.dumps(state) + "\n")
            shutil.rmtree(final, ignore_errors=True)
            os.replace(tmp, final)
            for old in self.own_checkpoints()[:-max(1, self.config.keep_checkpoints)]:
                shutil.rmtree(old, ignore_errors=True)
        if self.accelerator:
            self.accelerator.wait_for_everyone()
        return final

    def load_checkpoint(self, path: Path) -> None:
        """Restore model, optimizer, scheduler, step, elapsed time, curve and RNG from ``path``."""
        from safetensors.torch import load_model

        state = json.loads((path / STATE_FILE).read_text())
        load_model(self.unwrapped, str(path / "model.safetensors"))
        self.optimizer.load_state_dict(torch.load(path / "optimizer.pt", weights_only=False))
        self.scheduler.load_state_dict(torch.load(path / "scheduler.pt", weights_only=False))
        rng = path / f"rng_{self.rank}.pt"
        if rng.exists() and state.get("world", 1) == self.world:
            _set_rng_state(torch.load(rng, weights_only=False))
        else:
            log.warning("%s: %s has no RNG state for process %d of %d; reseeding", self.name, path, self.rank,
                        self.world)
            set_seed(self.config.seed + 1000003 * (int(state["step"]) + 1) + self.rank)
        self.step, self.elapsed_s = int(state["step"]), float(state["elapsed_s"])
        self.finished = bool(state.get("finished"))
        self.stopped_by = str(state.get("stopped_by", ""))
        self.curve = LearningCurve(list(state.get("curve", [])))

    def try_resume(self) -> Path | None:
        """Load the newest checkpoint with this run's fingerprint (None when there is none)."""
        if not self.config.resume:
            return None
        for path in reversed(self.checkpoints()):
            try:
                fp = json.loads((path / STATE_FILE).read_text()).get("fingerprint", "")
            except (OSError, json.JSONDecodeError):
                continue
            if fp != self.fingerprint:
                log.warning("%s: ignoring checkpoint %s (it belongs to another config)", self.name, path)
                continue
            self.load_checkpoint(path)
            log.info("%s: resumed from %s (step %d, %.1f min trained)", self.name, path, self.step,
                     self.elapsed_s / 60)
            return path
        return None

    # -- training
    def fit(self) -> TrainResult:
        """Train ``max_steps`` steps (or until the ``max_minutes`` safety cap or a non-finite loss); see TrainResult."""
        from tqdm import tqdm

        cfg = self.config
        resumed = self.try_resume()
        budget_s = cfg.max_minutes * 60 if cfg.max_minutes else math.inf
        if (self.finished and self.stopped_by == "max_minutes" and self.elapsed_s < budget_s
                and self.step < cfg.max_steps):
            self.finished = False  # stopped by an earlier, smaller wall-clock budget: train on
        if self.finished:
            if self.stopped_by == "max_minutes" and self.is_main:
                print(f"WARNING: {self.name}: phase {self.phase!r} loaded from {resumed} was CUT SHORT by the "
                      f"safety cap at step {self.step} of {cfg.max_steps}: its weights are of a shorter run than "
                      f"configured.", file=sys.stderr, flush=True)
            return TrainResult(self.step, self.stopped_by or "max_steps", f"{self.name}: already trained ({resumed})",
                               self.elapsed_s, self.curve, resumed, resumed=True)
        cpu0 = time.process_time()
        bar = tqdm(total=cfg.max_steps, initial=self.step, desc=f"{self.name}:{self.phase}", unit="step",
                   file=sys.stderr, mininterval=2.0,
                   disable=not (cfg.progress and self.is_main) or bool(os.environ.get("PIPELINES_NO_PROGRESS")))
        stopped_by, message = "max_steps", ""
        last_ckpt = resumed
        window: list[float] = []
        samples = 0
        t_last = time.perf_counter()
        self.model.train()
        time_up = self._max([self.elapsed_s / budget_s])[0] >= 1
        while self.step < cfg.max_steps:
            if time_up:
                stopped_by = "max_minutes"
                break
            batch = self.batch_fn(self.step, self.rank, self.world)
            out = self.loss_fn(self.model, batch)
            loss, extra = (out if isinstance(out, tuple) else (out, {}))
            bad = not bool(torch.isfinite(loss.detach()).all())
            if self._any(bad):
                stopped_by = "non_finite_loss"
                message = (f"{self.name}: non-finite training loss ({float(loss.detach()):.4g} on process "
                           f"{self.rank}) at step {self.step + 1} (phase {self.phase!r}); stopped before "
                           f"applying it. Last good checkpoint: {last_ckpt or 'none'}. Lower the learning rate, "
                           f"enable grad_clip, or check the inputs of that step.")
                log.error(message)
                break
            self.optimizer.zero_grad(set_to_none=True)
            if self.accelerator:
                self.accelerator.backward(loss)
                if cfg.grad_clip:
                    self.accelerator.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
            else:
                loss.backward()
                if cfg.grad_clip:
                    torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
            self.optimizer.step()
            self.step += 1
            samples += cfg.batch_size * self.world
            now = time.perf_counter()
            self.elapsed_s += now - t_last
            t_last = now
            by_steps, by_time = self._max([self.step / cfg.max_steps, self.elapsed_s / budget_s])
            self.scheduler.step(by_steps)
            time_up = by_time >= 1
            window.append(float(loss.detach()))
            bar.update()
            if self.step % cfg.log_every == 0 or self.step == cfg.max_steps:
                row = {"loss": self._mean(float(np.mean(window))), "lr": self.scheduler.get_last_lr()[0],
                       "time_s": self.elapsed_s, "cpu_s": time.process_time() - cpu0}
                row.update({k: self._mean(float(v)) for k, v in extra.items()})
                self.curve.add(self.step + self.step_offset, self.phase, **row)
                bar.set_postfix(loss=f"{row['loss']:.4f}")
                window.clear()
            if cfg.eval_every and self.step % cfg.eval_every == 0 and self.step < cfg.max_steps:
                self._evaluate()
                t_last = time.perf_counter()  # evaluation time is not training time
            if cfg.checkpoint_every and self.step % cfg.checkpoint_every == 0 and self.step < cfg.max_steps:
                last_ckpt = self.save_checkpoint()
                t_last = time.perf_counter()
        bar.close()
        if stopped_by != "non_finite_loss":
            self.stopped_by = stopped_by
            if window:
                self.curve.add(self.step + self.step_offset, self.phase, loss=self._mean(float(np.mean(window))),
                               lr=self.scheduler.get_last_lr()[0], time_s=self.elapsed_s)
            self._evaluate()
            self.finished = True
            last_ckpt = self.save_checkpoint() or last_ckpt
            message = (f"{self.name}: phase {self.phase!r} stopped by {stopped_by} at step {self.step} "
                       f"after {self.elapsed_s / 60:.2f} min")
            if stopped_by == "max_minutes":
                message = (f"{self.name}: phase {self.phase!r} CUT SHORT by the {cfg.max_minutes} min safety cap at "
                           f"step {self.step} of {cfg.max_steps} ({self.elapsed_s / 60:.2f} min): its weights and "
                           f"metrics are of a shorter run than configured (a slow or busy machine?). Raise or drop "
                           f"max_minutes and rerun for the configured model.")
                log.warning(message)
                if self.is_main:
                    print(f"WARNING: {message}", file=sys.stderr, flush=True)
            else:
                log.info(message)
        self.model.eval()
        return TrainResult(self.step, stopped_by, message, self.elapsed_s, self.curve, last_ckpt, samples)

    def _evaluate(self) -> None:
        if self.eval_fn is None:
            return
        if self.accelerator:
            self.accelerator.wait_for_everyone()
        if self.is_main:
            model = self.unwrapped
            model.eval()
            with torch.no_grad():
                metrics = self.eval_fn(model, self.step)
            model.train()
            if metrics:
                self.curve.add(self.step + self.step_offset, self.phase, time_s=self.elapsed_s, **metrics)
        if self.accelerator:
            self.accelerator.wait_for_everyone()


def default_param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """Trainable parameters in two groups: with decay (matrices) and without (biases, norms, embeddings' 1-D)."""
    decay, no_decay = [], []
    for _, p in model.named_parameters():
        if p.requires_grad:
            (decay if p.ndim >= 2 else no_decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def save_adapters(model: torch.nn.Module, path: Path) -> list[Path]:
    """Save every peft model inside ``model`` with ``save_pretrained`` under ``path/<module name>``."""
    try:
        from peft import PeftModel
    except ImportError:  # pragma: no cover
        return []
    out = []
    for name, m in model.named_modules():
        if isinstance(m, PeftModel):
            d = path / (name or "model")
            m.save_pretrained(str(d))
            out.append(d)
    return out


def _rng_state() -> dict[str, Any]:
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}


def _set_rng_state(s: dict[str, Any]) -> None:
    random.setstate(s["python"])
    np.random.set_state(s["numpy"])
    torch.set_rng_state(s["torch"])
    if s.get("cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(s["cuda"])


def phase_summary(result: TrainResult, config: TrainConfig, world: int, model: torch.nn.Module) -> dict[str, Any]:
    """The metrics entry of one training phase, the same in every stage: :meth:`TrainResult.summary`
    (steps of the budget, how it stopped, ``cut_short``, minutes, samples/s) plus parameter counts."""
    return {**result.summary(config, world), **trainable_summary(model)}


@dataclass
class Phase:
    """One phase of a model stage's training (the stages' recipe: a ``base`` phase, then LoRA).

    ``prepare(model)`` runs first (e.g. wraps the model with LoRA; it may return the wrapped model);
    ``param_groups(model)`` gives the optimizer's groups (default: decay / no decay); ``fingerprint``
    holds this phase's own fields of the resume fingerprint (the budget's fields are added).
    """

    name: str
    config: TrainConfig
    batch_fn: Callable[[int, int, int], Any]
    prepare: Callable[[torch.nn.Module], torch.nn.Module | None] | None = None
    param_groups: Callable[[torch.nn.Module], list[dict[str, Any]]] | None = None
    fingerprint: dict[str, Any] = field(default_factory=dict)


@dataclass
class PhasedRun:
    """What :func:`train_phases` leaves: the trained (unwrapped) model, one learning curve over every
    phase (one x axis), each phase's :func:`phase_summary`, and the last phase's trainer (``is_main``)."""

    model: torch.nn.Module
    curve: LearningCurve
    phases: dict[str, dict[str, Any]]
    trainer: Trainer | None

    @property
    def is_main(self) -> bool:
        return self.trainer is None or self.trainer.is_main

    @property
    def minutes(self) -> float:
        return round(sum(p["minutes"] for p in self.phases.values()), 2)


def train_phases(name: str, model: torch.nn.Module, phases: Sequence[Phase],
                 loss_fn: Callable[[torch.nn.Module, Any], Any], *, checkpoint_dir: str | Path,
                 fingerprint_base: dict[str, Any] | None = None,
                 eval_fn: Callable[[torch.nn.Module, int], dict[str, float]] | None = None) -> PhasedRun:
    """Run ``phases`` one after the other on ``model``: the loop every model stage shares.

    Each phase trains with its own :class:`Trainer` (checkpoints in ``checkpoint_dir/<phase>/``, steps
    counted on from the previous phase in the curve) and a resume fingerprint made of
    ``fingerprint_base``, the phase's own fields, its budget (:func:`schedule_fields`) and the budgets
    and steps of the phases before it, so a changed earlier phase never resumes a later one. A
    non-finite loss raises :class:`NonFiniteLossError` naming the phase and step.

    >>> import tempfile
    >>> m = torch.nn.Linear(2, 1); xs = torch.randn(32, 2); ys = xs.sum(1, keepdim=True)
    >>> def batches(step, rank, world):
    ...     i = EpochSampler(32, 8, seed=0).indices(step, rank, world)
    ...     return xs[i], ys[i]
    >>> cfg = TrainConfig(max_steps=5, lr=0.05, warmup_steps=0, progress=False, threads=None)
    >>> def freeze_bias(model):
    ...     model.bias.requires_grad_(False)
    >>> run = train_phases("demo", m, [Phase("base", cfg, batches), Phase("lora", cfg, batches, freeze_bias)],
    ...                    lambda mod, b: torch.nn.functional.mse_loss(mod(b[0]), b[1]),
    ...                    checkpoint_dir=tempfile.mkdtemp())
    >>> list(run.phases), [run.phases[p]["steps"] for p in run.phases], run.curve.rows[-1]["step"]
    (['base', 'lora'], [5, 5], 10)
    """
    if not phases:
        raise ValueError(f"{name}: no training phase (every phase is disabled)")
    names = [p.name for p in phases]
    if len(set(names)) != len(names):
        raise ValueError(f"{name}: phase names must differ, got {names}")
    curve = LearningCurve()
    summaries: dict[str, dict[str, Any]] = {}
    before: list[dict[str, Any]] = []  # the phases already trained: their budgets and steps
    offset = 0
    trainer = None
    for ph in phases:
        if ph.prepare is not None:
            out = ph.prepare(model)
            model = out if out is not None else model
        fp = fingerprint({**(fingerprint_base or {}), **ph.fingerprint, "phase": ph.name,
                          "train": schedule_fields(ph.config), "before": before})
        trainer = Trainer(name, model, ph.config, loss_fn, ph.batch_fn,
                          param_groups=ph.param_groups(model) if ph.param_groups else None, eval_fn=eval_fn,
                          checkpoint_dir=Path(checkpoint_dir) / ph.name, phase=ph.name, step_offset=offset,
                          fingerprint=fp)
        res = trainer.fit()
        if not res.ok:
            raise NonFiniteLossError(f"{name}, phase {ph.name}: {res.message}")
        model = trainer.unwrapped
        curve.extend(res.curve)
        summaries[ph.name] = phase_summary(res, ph.config, trainer.world, model)
        before.append({"phase": ph.name, "train": schedule_fields(ph.config), "steps": res.step})
        offset += res.step
    return PhasedRun(model, curve, summaries, trainer)


def trainable_summary(model: torch.nn.Module) -> dict[str, int]:
    """Parameter counts: total and trainable."""
    total = sum(p.numel() for p in model.parameters())
    train = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return {"parameters": int(total), "trainable": int(train)}


# Fields of TrainConfig that do not change the weights a run trains: left out of run fingerprints, so
# a resume with another cap, thread count or progress setting still resumes (threads do change the
# floating-point order: results are identical for one thread count, see README's model section).
RUNTIME_KEYS = ("max_minutes", "resume", "progress", "threads", "eval_every", "checkpoint_every", "log_every",
                "keep_checkpoints")


def schedule_fields(config: TrainConfig) -> dict[str, Any]:
    """The fields of ``config`` that decide the trained weights (everything but :data:`RUNTIME_KEYS`)."""
    return {k: v for k, v in as_dict(config).items() if k not in RUNTIME_KEYS}


def as_dict(config: TrainConfig) -> dict[str, Any]:
    """The config as a JSON-able dict (for metrics files and fingerprints)."""
    d = asdict(config)
    d["betas"] = list(d["betas"])
    return d


def iterate_minibatches(n: int, batch_size: int) -> Iterable[slice]:
    """Slices covering range(n) in order (evaluation loops)."""
    for s in range(0, n, batch_size):
        yield slice(s, min(n, s + batch_size))
