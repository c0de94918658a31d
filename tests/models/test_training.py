"""The shared training loop: resumption, NaN stop, budgets, curves, and a 2-process accelerate run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from pipelines.models.training import EpochSampler, LearningCurve, TrainConfig, Trainer

ROOT = Path(__file__).resolve().parents[2]


def _model(seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    # dropout makes the run depend on the RNG stream, which a resumption must restore
    return torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.ReLU(), torch.nn.Dropout(0.2), torch.nn.Linear(16, 1))


XS = torch.randn(64, 4, generator=torch.Generator().manual_seed(1))
YS = XS.sum(1, keepdim=True)


def _batch_fn(step, rank, world):
    idx = EpochSampler(len(XS), 8, seed=3).indices(step, rank, world)
    return XS[idx], YS[idx]


def _loss_fn(m, b):
    return torch.nn.functional.mse_loss(m(b[0]), b[1]), {"abs_err": 0.0}


def _config(**kw) -> TrainConfig:
    base = dict(max_steps=20, lr=0.01, warmup_steps=3, checkpoint_every=5, log_every=2, progress=False,
                threads=None, seed=0)
    return TrainConfig(**{**base, **kw})


def _weights(m: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in m.state_dict().items()}


class _Killed(Exception):
    pass


def test_resume_after_kill_reproduces_uninterrupted_run(tmp_path):
    ref = Trainer("ref", _model(), _config(), _loss_fn, _batch_fn, checkpoint_dir=tmp_path / "ref", fingerprint="x")
    res_ref = ref.fit()
    assert res_ref.stopped_by == "max_steps" and res_ref.step == 20

    def dying_batch_fn(step, rank, world):
        if step == 12:
            raise _Killed  # the process dies between checkpoints 10 and 15
        return _batch_fn(step, rank, world)

    first = Trainer("run", _model(), _config(), _loss_fn, dying_batch_fn, checkpoint_dir=tmp_path / "run",
                    fingerprint="x")
    with pytest.raises(_Killed):
        first.fit()
    assert [p.name for p in first.checkpoints()][-1] == "step_0000010"
    ckpt = first.checkpoints()[-1]
    assert {"model.safetensors", "optimizer.pt", "scheduler.pt", "rng_0.pt", "trainer_state.json"} <= \
        {p.name for p in ckpt.iterdir()}
    # a new process: fresh model with other initial weights, same checkpoint folder
    second = Trainer("run", _model(seed=99), _config(), _loss_fn, _batch_fn, checkpoint_dir=tmp_path / "run",
                     fingerprint="x")
    res = second.fit()
    assert res.step == 20 and res.stopped_by == "max_steps"
    got, want = _weights(second.unwrapped), _weights(ref.unwrapped)
    assert all(torch.equal(got[k], want[k]) for k in want)
    assert [r["step"] for r in res.curve.rows if "loss" in r][:3] == [2, 4, 6]  # curve carried over
    # a finished run is not trained again
    third = Trainer("run", _model(seed=5), _config(), _loss_fn, _batch_fn, checkpoint_dir=tmp_path / "run",
                    fingerprint="x")
    res3 = third.fit()
    assert res3.resumed and res3.stopped_by == "max_steps" and not res3.cut_short  # how it stopped, not "finished"
    assert res3.summary(_config())["resumed"] is True and res.summary(_config())["resumed"] is False
    assert all(torch.equal(_weights(third.unwrapped)[k], want[k]) for k in want)


def test_checkpoint_of_another_config_is_not_resumed(tmp_path):
    Trainer("a", _model(), _config(max_steps=10), _loss_fn, _batch_fn, checkpoint_dir=tmp_path, fingerprint="a").fit()
    t = Trainer("b", _model(), _config(max_steps=10), _loss_fn, _batch_fn, checkpoint_dir=tmp_path, fingerprint="b")
    assert t.try_resume() is None and t.step == 0


def test_checkpoints_of_another_config_never_crowd_out_this_runs_own(tmp_path):
    """Pruning keeps this run's newest checkpoints: another config's, numbered higher, stay but do not count."""
    old = Trainer("run", _model(), _config(max_steps=30, checkpoint_every=10), _loss_fn, _batch_fn,
                  checkpoint_dir=tmp_path, fingerprint="old")
    old.fit()
    assert [p.name for p in old.checkpoints()] == ["step_0000020", "step_0000030"]

    def dying_batch_fn(step, rank, world):
        if step == 12:
            raise _Killed
        return _batch_fn(step, rank, world)

    new = Trainer("run", _model(), _config(keep_checkpoints=2), _loss_fn, dying_batch_fn, checkpoint_dir=tmp_path,
                  fingerprint="new")
    with pytest.raises(_Killed):
        new.fit()
    assert [p.name for p in new.own_checkpoints()] == ["step_0000005", "step_0000010"]
    assert {"step_0000020", "step_0000030"} <= {p.name for p in new.checkpoints()}   # not deleted either
    again = Trainer("run", _model(seed=5), _config(keep_checkpoints=2), _loss_fn, _batch_fn, checkpoint_dir=tmp_path,
                    fingerprint="new")
    assert again.try_resume() is not None and again.step == 10


def test_nan_loss_stops_with_a_message_naming_the_step(tmp_path):
    def loss_fn(m, b):
        loss = torch.nn.functional.mse_loss(m(b[0]), b[1])
        return loss * float("nan") if t.step == 6 else loss

    t = Trainer("nanny", _model(), _config(), loss_fn, _batch_fn, checkpoint_dir=tmp_path, fingerprint="n")
    res = t.fit()
    assert res.stopped_by == "non_finite_loss" and not res.ok
    assert "step 7" in res.message and "nanny" in res.message and "step_0000005" in res.message
    assert res.step == 6
    assert all(torch.isfinite(p).all() for p in t.unwrapped.parameters())  # the bad step was not applied


def test_wall_clock_budget_stops_early(tmp_path):
    import time

    def slow_batches(step, rank, world):
        time.sleep(0.02)
        return _batch_fn(step, rank, world)

    t = Trainer("slow", _model(), _config(max_steps=10_000, max_minutes=0.3 / 60, schedule="linear",
                                          min_lr_ratio=0.0), _loss_fn, slow_batches,
                checkpoint_dir=tmp_path, fingerprint="s")
    res = t.fit()
    assert res.stopped_by == "max_minutes" and 3 <= res.step < 100
    assert res.cut_short and "CUT SHORT" in res.message and f"step {res.step} of 10000" in res.message
    summary = res.summary(t.config)
    assert summary["cut_short"] is True and summary["steps"] == res.step and summary["max_steps"] == 10_000
    # the schedule follows the steps, never the clock: cut early, the lr is still near its peak
    assert t.scheduler.get_last_lr()[0] == pytest.approx(0.01 * (1 - res.step / 10_000), rel=1e-3)
    # loaded again under the same cap (dvc repro of an unchanged stage), it is still reported cut short
    again = Trainer("slow", _model(), t.config, _loss_fn, slow_batches, checkpoint_dir=tmp_path, fingerprint="s")
    res2 = again.fit()
    assert res2.resumed and res2.step == res.step and res2.stopped_by == "max_minutes" and res2.cut_short
    assert res2.summary(t.config)["cut_short"] is True


def test_a_run_is_the_same_whatever_the_clock_and_the_machine_load(tmp_path):
    """Same seed, config and thread count -> bitwise-identical weights, curve and lr, even when one run
    is slowed (a busy machine) and carries a generous safety cap (issue 9: budgets in steps)."""
    import time

    def slow_batches(step, rank, world):
        time.sleep(0.005)
        return _batch_fn(step, rank, world)

    runs = []
    for i, (batches, cap) in enumerate(((_batch_fn, None), (slow_batches, 5.0))):
        t = Trainer("same", _model(), _config(max_steps=30, threads=2, max_minutes=cap, checkpoint_every=0),
                    _loss_fn, batches, checkpoint_dir=tmp_path / str(i), fingerprint="same")
        res = t.fit()
        assert res.stopped_by == "max_steps" and not res.cut_short
        runs.append((_weights(t.unwrapped), [r["loss"] for r in res.curve.rows if "loss" in r],
                     t.scheduler.get_last_lr()))
    (w0, loss0, lr0), (w1, loss1, lr1) = runs
    assert all(torch.equal(w0[k], w1[k]) for k in w0) and loss0 == loss1 and lr0 == lr1


def test_learning_curve_files_and_figure(tmp_path):
    evals = []

    def eval_fn(m, step):
        evals.append(step)
        return {"val_metric": float(step)}

    res = Trainer("curve", _model(), _config(max_steps=10, eval_every=5), _loss_fn, _batch_fn, eval_fn=eval_fn,
                  checkpoint_dir=None).fit()
    assert evals == [5, 10]
    res.curve.save(tmp_path / "c.csv", tmp_path / "c.json")
    png = res.curve.plot(tmp_path / "figs" / "m_learning_curve.png", "m")
    assert png.stat().st_size > 1000
    rows = json.loads((tmp_path / "c.json").read_text())
    assert [r["val_metric"] for r in rows if "val_metric" in r] == [5.0, 10.0]
    assert (tmp_path / "c.csv").read_text().splitlines()[0].startswith("step,phase")
    assert LearningCurve.load_json(tmp_path / "c.json").rows == rows


def test_epoch_sampler_covers_every_example_once_per_epoch_across_processes():
    s = EpochSampler(12, 3, seed=0)
    seen = np.concatenate([s.indices(step, rank, 2) for step in range(2) for rank in range(2)])
    assert sorted(seen.tolist()) == list(range(12))
    assert not np.array_equal(s.indices(4), EpochSampler(12, 3, seed=1).indices(4))


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="unknown training keys"):
        TrainConfig.from_dict({"max_step": 3})
    with pytest.raises(ValueError, match="schedule"):
        TrainConfig(schedule="exp")


SCRIPT = textwrap.dedent('''
    import json, sys, torch
    from pipelines.models.training import EpochSampler, TrainConfig, Trainer
    out = sys.argv[1]
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 1))
    xs = torch.randn(64, 4, generator=torch.Generator().manual_seed(1)); ys = xs.sum(1, keepdim=True)
    def batch_fn(step, rank, world):
        idx = EpochSampler(64, 4, seed=0).indices(step, rank, world)
        return xs[idx], ys[idx]
    def loss_fn(m, b):
        return torch.nn.functional.mse_loss(m(b[0]), b[1])
    cfg = TrainConfig(max_steps=6, lr=0.01, warmup_steps=0, checkpoint_every=3, progress=False, threads=1)
    t = Trainer("ddp", model, cfg, loss_fn, batch_fn, checkpoint_dir=out + "/ckpt", fingerprint="d")
    res = t.fit()
    w = torch.cat([p.detach().flatten() for p in t.unwrapped.parameters()])
    json.dump({"rank": t.rank, "world": t.world, "step": res.step, "stopped_by": res.stopped_by,
               "weights": w.tolist()}, open(f"{out}/rank{t.rank}.json", "w"))
''')


def test_accelerate_launch_two_cpu_processes(tmp_path):
    """Two CPU processes (gloo) train one model in step.

    accelerate 1.16's ``--cpu --num_processes 2`` starts a single process unless MPI is set up
    (``--mpirun_hostfile``); ``--multi_gpu --num_processes 2`` starts two through torchrun, and
    the Trainer's Accelerator(cpu=True) (no CUDA here) joins them into one gloo group.
    """
    script = tmp_path / "train.py"
    script.write_text(SCRIPT)
    exe = Path(sys.executable).with_name("accelerate")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    launcher = ["--multi_gpu"]
    proc = subprocess.run([str(exe), "launch", "--num_processes", "2", "--num_machines", "1", *launcher,
                           "--main_process_port", "29517",
                           "--mixed_precision", "no", "--dynamo_backend", "no", str(script), str(tmp_path)],
                          capture_output=True, text=True, env=env, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r0, r1 = (json.loads((tmp_path / f"rank{k}.json").read_text()) for k in (0, 1))
    assert r0["world"] == r1["world"] == 2 and r0["step"] == r1["step"] == 6
    assert r0["weights"] == r1["weights"]  # gradients were averaged: both processes hold the same model
    ckpt = tmp_path / "ckpt" / "step_0000006"
    assert (ckpt / "rng_0.pt").exists() and (ckpt / "rng_1.pt").exists()


# ------------------------------------------------------------------------------ the shared phase loop
def _plan(base_steps: int = 6, lora_steps: int = 4):
    from pipelines.models.training import Phase

    def freeze_first(m):  # stands in for wrapping with LoRA: the second phase trains fewer weights
        m[0].requires_grad_(False)
        return m

    return [Phase("base", _config(max_steps=base_steps), _batch_fn),
            Phase("lora", _config(max_steps=lora_steps), _batch_fn, prepare=freeze_first, fingerprint={"r": 4})]


def _same(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    wa, wb = _weights(a), _weights(b)
    return wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


def test_train_phases_runs_in_order_on_one_axis_and_resumes_finished_phases(tmp_path):
    from pipelines.models.training import train_phases

    run = train_phases("t", _model(), _plan(), _loss_fn, checkpoint_dir=tmp_path, fingerprint_base={"data": "a"})
    assert list(run.phases) == ["base", "lora"] and run.is_main
    assert [run.phases[p]["steps"] for p in run.phases] == [6, 4]
    assert run.phases["lora"]["trainable"] < run.phases["base"]["trainable"]  # prepare ran before the phase
    steps = [r["step"] for r in run.curve.rows]
    assert steps == sorted(steps) and steps[-1] == 10  # the second phase counts on from the first
    assert {r["phase"] for r in run.curve.rows} == {"base", "lora"}
    again = train_phases("t", _model(), _plan(), _loss_fn, checkpoint_dir=tmp_path, fingerprint_base={"data": "a"})
    assert [again.phases[p]["stopped_by"] for p in again.phases] == ["max_steps", "max_steps"]
    assert [again.phases[p]["resumed"] for p in again.phases] == [True, True]
    assert [run.phases[p]["resumed"] for p in run.phases] == [False, False]
    assert _same(run.model, again.model)


def test_a_changed_earlier_phase_never_resumes_a_later_one(tmp_path):
    from pipelines.models.training import train_phases

    train_phases("t", _model(), _plan(), _loss_fn, checkpoint_dir=tmp_path)
    longer = train_phases("t", _model(), _plan(base_steps=8), _loss_fn, checkpoint_dir=tmp_path)
    # base retrains (another budget); lora's checkpoints were made on top of the old base: not resumed
    assert [longer.phases[p]["stopped_by"] for p in longer.phases] == ["max_steps", "max_steps"]
    fresh = train_phases("t", _model(), _plan(base_steps=8), _loss_fn, checkpoint_dir=tmp_path / "fresh")
    assert _same(longer.model, fresh.model)


def test_train_phases_names_the_phase_of_a_non_finite_loss(tmp_path):
    from pipelines.models.training import NonFiniteLossError, Phase, train_phases

    def nan_loss(m, b):
        return m(b[0]).sum() * float("nan")

    with pytest.raises(NonFiniteLossError, match="phase base"):
        train_phases("t", _model(), [Phase("base", _config(), _batch_fn)], nan_loss, checkpoint_dir=tmp_path)
    with pytest.raises(ValueError, match="no training phase"):
        train_phases("t", _model(), [], _loss_fn, checkpoint_dir=tmp_path)
    with pytest.raises(ValueError, match="must differ"):
        train_phases("t", _model(), [Phase("a", _config(), _batch_fn)] * 2, _loss_fn, checkpoint_dir=tmp_path)


def test_numbers_given_as_strings_are_read_and_bad_ones_name_the_key():
    """``gcmp.adapt.train.lr=5e-4`` on a command line arrives as the string "5e-4" (YAML 1.1 floats need
    a dot); it used to fail inside __post_init__ with a TypeError comparing str and int."""
    from pipelines.models.training import TrainConfig

    tc = TrainConfig.from_dict({"lr": "5e-4", "max_steps": "10", "max_minutes": "1e1"})
    assert (tc.lr, tc.max_steps, tc.max_minutes) == (5e-4, 10, 10.0)
    with pytest.raises(ValueError, match="training key lr must be a number, got 'fast'"):
        TrainConfig.from_dict({"lr": "fast"})
