"""The demos stage: LeRobot round trip, sub-instruction labels, determinism, atomic output, bad inputs."""

import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipelines import demos
from pipelines.config import ROOT, compose
from pipelines.datasets import demos as ddemos
from pipelines.datasets import subgoals as sg

TASKS = "[visual_manipulation,rotate,follow_order,sweep_without_exceeding]"


def _cfg(tmp: Path, *extra: str):
    return compose([f"demos.out_dir={tmp / 'demos'}", f"demos.metrics={tmp / 'demos.json'}", "demos.episodes=2",
                    f"demos.tasks={TASKS}", "demos.image_height=64", "demos.image_width=128", *extra])


def _tree_hash(path: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(path).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demos")
    cfg = _cfg(tmp)
    metrics = demos.run(cfg)
    return tmp, cfg, metrics


def test_round_trip_through_lerobot(built):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    tmp, cfg, metrics = built
    root = tmp / "demos" / "lerobot"
    ds = LeRobotDataset(cfg.demos.repo_id, root=root, video_backend="pyav")
    side = ddemos.read_sidecar(root)
    assert ds.num_episodes == len(side) == metrics["episodes"] == 8
    assert ds.num_frames == metrics["frames"] == sum(s["length"] for s in side)
    assert ds.fps == 10
    starts = np.cumsum([0] + [s["length"] for s in side])
    for e, s in enumerate(side):
        subs = s["sub_instructions"]
        assert subs[0]["start"] == 0 and subs[-1]["end"] == s["length"]
        assert all(a["end"] == b["start"] for a, b in zip(subs, subs[1:], strict=False))
        # the first, the last and every boundary frame carry the sub-instruction of their range
        probe = sorted({0, s["length"] - 1} | {g["start"] for g in subs} | {g["end"] - 1 for g in subs})
        for t in probe:
            item = ds[int(starts[e] + t)]
            k = next(g for g in subs if g["start"] <= t < g["end"])
            assert item["task"] == k["text"], (e, t)
            assert int(item["subgoal_index"]) == k["index"]
            assert int(item["episode_index"]) == e and int(item["frame_index"]) == t
            img = item["observation.images.top"]
            assert tuple(img.shape) == (3, 64, 128) and float(img.std()) > 0.01
            assert tuple(item["observation.images.front"].shape) == (3, 64, 128)
        assert s["task"] in TASKS and s["instruction"] and s["seed"] < 100000
        for g in subs:
            assert g["positive"] != g["negative"] and " not " in g["negative"]


def test_decoded_frames_show_the_recorded_scene(built):
    """The reset frame decodes to (nearly) the image the env renders for that seed and level."""
    from pipelines.sim.world import WorldConfig
    from pipelines.tasks.env import TabletopEnv

    tmp, cfg, _ = built
    ds, side = ddemos.load_demos(tmp / "demos" / "lerobot", cfg.demos.repo_id)
    s = side[0]
    env = TabletopEnv("vima", s["task"], s["level"], WorldConfig(image_height=64, image_width=128),
                      segmentation=False, render_assets=False)
    obs, _ = env.reset(seed=s["seed"])
    env.close()
    for cam in ("top", "front"):
        decoded = (ds[0][f"observation.images.{cam}"].numpy().transpose(1, 2, 0) * 255).astype(np.float32)
        err = np.abs(decoded - obs[f"rgb_{cam}"].astype(np.float32)).mean()
        assert err < 8.0, (cam, err)  # lossy video, same picture
    # and a frame of another scene does not match
    other = (ds[int(side[0]["length"]) + 1]["observation.images.top"].numpy().transpose(1, 2, 0) * 255)
    assert np.abs(other - obs["rgb_top"].astype(np.float32)).mean() > 8.0


def test_the_default_codec_keeps_the_rendered_pixels(tmp_path):
    """The models read these frames through a tower pretrained on raw renders: the default codec (crf 18, 4:4:4
    chroma) decodes close to the render, much closer than LeRobot's default quality (crf 30, 4:2:0), which cut
    the tower's per-object shape accuracy from 92% to 73% (conf/demos/default.yaml)."""
    from pipelines.sim.world import WorldConfig
    from pipelines.tasks.env import TabletopEnv

    env = TabletopEnv("vima", "visual_manipulation", "L1", WorldConfig(image_height=64, image_width=128),
                      segmentation=False, render_assets=False)
    ep = ddemos.record_oracle_episode(env, 20001, 10)
    env.close()
    cfg = compose()
    errs = {}
    for name, kw in (("default", {"crf": cfg.demos.crf, "pix_fmt": cfg.demos.pix_fmt}),
                     ("lerobot", {"crf": 30, "pix_fmt": "yuv420p"})):
        w = ddemos.DemoWriter(tmp_path / name, 10, (64, 128), **kw)
        w.add_episode(ep)
        w.finalize()
        ds, _ = ddemos.load_demos(tmp_path / name)
        errs[name] = float(np.mean([np.abs(ds[t]["observation.images.top"].numpy().transpose(1, 2, 0) * 255
                                           - ep.frames[t].images["top"].astype(np.float32)).mean()
                                    for t in range(0, len(ep.frames), 5)]))
    assert errs["default"] < 1.5 and errs["default"] < 0.75 * errs["lerobot"], errs


def test_state_action_and_task_indices(built):
    tmp, cfg, _ = built
    root = tmp / "demos" / "lerobot"
    data = pd.concat([pd.read_parquet(p) for p in sorted((root / "data").rglob("*.parquet"))])
    tasks = pd.read_parquet(root / "meta" / "tasks.parquet")
    side = ddemos.read_sidecar(root)
    # task indices follow the first appearance of each sub-instruction, episode by episode (not the
    # hash order LeRobot would use: follow_order episodes have three sub-instructions each)
    seen = list(dict.fromkeys(g["text"] for s in side for g in s["sub_instructions"]))
    by_index = tasks.reset_index().sort_values("task_index")
    assert list(by_index["task"]) == seen
    state = np.stack(data["observation.state"].to_numpy())
    action = np.stack(data["action"].to_numpy())
    assert state.shape[1] == 5 and action.shape[1] == 6
    sweep = data["episode_index"].isin([i for i, s in enumerate(side) if s["task"] == "sweep_without_exceeding"])
    assert (state[sweep.to_numpy(), 0] == 1).all() and (state[~sweep.to_numpy(), 0] == 0).all()  # spatula / suction
    assert set(action[sweep.to_numpy(), 0]) == {1.0} and set(action[~sweep.to_numpy(), 0]) == {0.0}
    assert state[:, 4].max() == 1.0  # the suction cup carried something at some frame
    rot = [i for i, s in enumerate(side) if s["task"] == "rotate"]
    a_rot = action[data["episode_index"].isin(rot).to_numpy(), 5]
    assert np.all(np.abs(a_rot) > math.radians(20))  # rotate: every frame carries its yaw change


def test_metrics_readme_and_mcap(built):
    tmp, cfg, metrics = built
    saved = json.loads((tmp / "demos.json").read_text())
    assert saved["episodes"] == 8 and saved["tasks"]["rotate"]["episodes"] == 2
    assert saved["tasks"]["sweep_without_exceeding"]["level"] == "L1"
    assert saved["oracle_success_rate"] == 1.0 and saved["bytes"] > 0 and saved["frames"] > 8
    assert saved["tasks"]["follow_order"]["sub_instructions"] == 6  # 3 moves per episode
    readme = (tmp / "demos" / "README.md").read_text()
    assert 'LeRobotDataset("local/vima_demos"' in readme and "| rotate | L1 | 2 |" in readme
    logs = sorted(p.name for p in (tmp / "demos" / "mcap").glob("*.mcap"))
    assert logs == ["follow_order__L1__20000.mcap", "rotate__L1__20000.mcap", "sweep_without_exceeding__L1__20000.mcap",
                    "visual_manipulation__L1__20000.mcap"]
    assert not list(tmp.glob(".demos.*"))  # no staging folder left behind


def test_same_config_and_seed_give_the_same_rows(built, tmp_path):
    tmp, cfg, metrics = built
    again = demos.run(_cfg(tmp_path))
    a, b = tmp / "demos" / "lerobot", tmp_path / "demos" / "lerobot"
    for rel in ("data/chunk-000/file-000.parquet", "meta/tasks.parquet"):
        assert pd.read_parquet(a / rel).equals(pd.read_parquet(b / rel)), rel
    assert (a / ddemos.SIDECAR).read_text() == (b / ddemos.SIDECAR).read_text()
    drop = ("config",)
    assert {k: v for k, v in metrics.items() if k not in drop} == {k: v for k, v in again.items() if k not in drop}


@pytest.mark.parametrize("workers", [0, 2])
def test_the_dataset_is_the_same_whatever_the_number_of_recording_workers(built, tmp_path, workers):
    tmp, cfg, metrics = built
    assert cfg.demos.workers == 1  # the fixture records in one worker process beside the writer
    again = demos.run(_cfg(tmp_path, f"demos.workers={workers}"))
    assert _tree_hash(tmp_path / "demos" / "lerobot") == _tree_hash(tmp / "demos" / "lerobot")
    assert _tree_hash(tmp_path / "demos" / "mcap") == _tree_hash(tmp / "demos" / "mcap")
    drop = ("config",)
    assert {k: v for k, v in metrics.items() if k not in drop} == {k: v for k, v in again.items() if k not in drop}


def test_a_failure_in_a_recording_worker_names_the_episode():
    from pipelines.config import world_config
    from pipelines.datasets.demo_pool import OracleRecorder
    from pipelines.tasks.suite import suite_of

    cfg = compose([])
    with OracleRecorder(suite_of(cfg), world_config(cfg), fps=10, workers=1) as rec:
        with pytest.raises(RuntimeError, match=r"no_such_task/L1/5 failed in a worker: KeyError"):
            next(rec.episodes("no_such_task", "L1", [5, 6]))
    with pytest.raises(ValueError, match="workers"):
        OracleRecorder(suite_of(cfg), world_config(cfg), fps=10, workers=-1)


def test_only_successful_episodes_are_kept(tmp_path, monkeypatch):
    real = ddemos.record_oracle_episode

    def flaky(env, seed, fps=10.0, on_frame=None):
        ep = real(env, seed, fps, on_frame)
        if seed == 20000:
            ep.success, ep.outcome, ep.reason = False, "execution_failure", "injected"
        return ep

    monkeypatch.setattr(ddemos, "record_oracle_episode", flaky)  # in this process: workers=0
    m = demos.run(_cfg(tmp_path, "demos.tasks=[rotate]", "demos.mcap_per_task=0", "demos.workers=0"))
    t = m["tasks"]["rotate"]
    assert (t["episodes"], t["attempts"], t["oracle_success_rate"]) == (2, 3, round(2 / 3, 6))
    assert t["failed_seeds"] == {"20000": "execution_failure: injected"}
    side = ddemos.read_sidecar(tmp_path / "demos" / "lerobot")
    assert [s["seed"] for s in side] == [20001, 20002]


def test_an_interrupted_run_leaves_the_previous_output(built, tmp_path, monkeypatch):
    tmp, cfg, _ = built
    before = _tree_hash(tmp / "demos")
    calls = {"n": 0}
    real = ddemos.DemoWriter.add_episode

    def dying(self, ep):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # as a Ctrl-C / kill mid-way
        return real(self, ep)

    monkeypatch.setattr(ddemos.DemoWriter, "add_episode", dying)
    with pytest.raises(KeyboardInterrupt):
        demos.run(cfg)
    assert _tree_hash(tmp / "demos") == before
    assert not list(tmp.glob(".demos.*"))
    # with no previous output there is still none
    calls["n"] = 0
    with pytest.raises(KeyboardInterrupt):
        demos.run(_cfg(tmp_path))
    assert not (tmp_path / "demos").exists() and not list(tmp_path.glob(".demos.*"))


@pytest.mark.slow
def test_a_killed_process_leaves_no_output(tmp_path):
    """SIGKILL mid-run (no cleanup at all): no data/demos appears; the next run removes the leftovers."""
    out = tmp_path / "demos"
    cmd = [sys.executable, "-m", "pipelines.demos", f"demos.out_dir={out}", f"demos.metrics={tmp_path / 'm.json'}",
           f"demos.headline={tmp_path / 'h.json'}", "demos.episodes=50", "demos.tasks=[visual_manipulation]"]
    p = subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "PIPELINES_NO_PROGRESS": "1"},
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob(".demos.staging*/lerobot/meta/tasks.parquet")):
        time.sleep(0.2)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert list(tmp_path.glob(".demos.staging*")), "the run was killed before it started writing"
    assert not out.exists()
    demos.run(compose([f"demos.out_dir={out}", f"demos.metrics={tmp_path / 'm.json'}", "demos.episodes=1",
                       "demos.tasks=[rotate]", "demos.mcap_per_task=0"]))
    assert out.exists() and not list(tmp_path.glob(".demos.staging*"))


def test_a_missing_or_corrupted_input_names_the_file(built, tmp_path):
    import shutil

    tmp, cfg, _ = built
    root = tmp_path / "copy"
    shutil.copytree(tmp / "demos" / "lerobot", root)
    side = root / ddemos.SIDECAR
    lines = side.read_text().splitlines()
    side.write_text("\n".join([lines[0], lines[1][: len(lines[1]) // 2], *lines[2:]]) + "\n")
    with pytest.raises(ValueError, match=rf"{side}:2: corrupted"):
        ddemos.load_demos(root)
    side.unlink()
    with pytest.raises(FileNotFoundError, match=str(side)):
        ddemos.load_demos(root)
    info = root / "meta" / "info.json"
    info.write_text("{not json")
    with pytest.raises(ValueError, match=str(info)):
        ddemos.load_demos(root)
    info.unlink()
    with pytest.raises(FileNotFoundError, match=str(info)):
        ddemos.load_demos(root)


@pytest.mark.parametrize("override, field", [("demos.tasks=[no_such_task]", "demos.tasks"),
                                             ("demos.levels=[L9]", "demos.levels"),
                                             ("demos.seed_start=99999", "demos.seed_start"),
                                             ("demos.episodes=0", "demos.episodes"),
                                             ("demos.workers=-1", "demos.workers"),
                                             ("demos.workers=two", "demos.workers"),
                                             ("demos.pix_fmt=yuv999p", "demos.pix_fmt")])
def test_bad_settings_name_the_field(tmp_path, override, field):
    with pytest.raises(ValueError, match=field):
        demos.run(_cfg(tmp_path, override))
    assert not (tmp_path / "demos").exists()


def test_level_selection():
    cfg = compose(["demos.tasks=[rotate,follow_motion,sweep_without_exceeding]"])
    assert demos.selection(cfg) == [("rotate", "L1"), ("follow_motion", "L4"), ("sweep_without_exceeding", "L1")]
    cfg = compose(["demos.tasks=[rotate,sweep_without_exceeding]", "demos.levels=all"])
    assert demos.selection(cfg) == [("rotate", "L1"), ("rotate", "L2"), ("rotate", "L3"),
                                    ("sweep_without_exceeding", "L1"), ("sweep_without_exceeding", "L2")]
    cfg = compose(["demos.tasks=[rotate,follow_motion]", "demos.levels=[L3]"])
    assert demos.selection(cfg) == [("rotate", "L3")]


# ------------------------------------------------------------------------------ sub-goal labels
def _world(objs):
    from pipelines.sim.world import ObjectInstance, World

    w = World([ObjectInstance(*o) for o in objs])
    w.settle()
    return w


def _pick_place(w, i, to, rotation=0.0, initial=None):
    from pipelines.sim.effectors import pick_place

    before = w.poses()
    initial = before if initial is None else initial
    p = w.pose(i)[:2]
    r = pick_place(w, p, to, rotation)
    act = {"primitive": "pick_place", "pose0": list(p), "pose1": list(to), "rotation": rotation}
    return sg.describe_step(w, act, r.picked, before, initial)


def test_sub_instructions_for_pick_and_place_kinds():
    w = _world([("block", "red", 0.4, 0.2), ("bowl", "blue", 0.6, -0.2), ("block", "green", 0.45, -0.3),
                ("letter_r", "yellow", 0.6, 0.3)])
    initial = w.poses()
    facts = [_pick_place(w, 0, (0.6, -0.2), initial=initial)]  # into the bowl
    facts.append(_pick_place(w, 3, w.pose(2)[:2], initial=initial))  # onto the green block
    facts.append(_pick_place(w, 3, (0.7, 0.4), initial=initial))  # to an empty spot: top left
    facts.append(_pick_place(w, 3, w.pose(3)[:2], math.radians(90), initial=initial))  # rotate in place
    facts.append(_pick_place(w, 3, initial[3][:2], initial=initial))  # back where it was
    for k, f in enumerate(facts):
        f.step, f.frames = k, (k, k + 1)
    goals = sg.subgoals_from_steps(facts)
    got = [(g.kind, g.text, g.positive, g.negative) for g in goals]
    assert got == [
        ("put_in", "put the red block into the blue bowl", "the red block is in the blue bowl",
         "the red block is not in the blue bowl"),
        ("put_on", "put the yellow letter R on the green block", "the yellow letter R is on the green block",
         "the yellow letter R is not on the green block"),
        ("move_to", "move the yellow letter R to the top left of the table",
         "the yellow letter R is in the top left of the table",
         "the yellow letter R is not in the top left of the table"),
        ("rotate", "rotate the yellow letter R 90 degrees", "the yellow letter R is rotated 90 degrees",
         "the yellow letter R is not rotated 90 degrees"),
        ("put_back", "put the yellow letter R back where it was", "the yellow letter R is back where it was",
         "the yellow letter R is not back where it was"),
    ]
    assert [(g.start, g.end) for g in goals] == [(k, k + 1) for k in range(5)]


def test_consecutive_pushes_of_one_block_are_one_sweep():
    from pipelines.sim.effectors import pick_place

    w = _world([("three_sided_rectangle", "blue", 0.6, 0.0), ("small_block", "red", 0.35, 0.0),
                ("small_block", "green", 0.35, 0.3)])
    before = w.poses()
    facts = []
    for k, (a, b) in enumerate([((0.30, 0.0), (0.40, 0.0)), ((0.38, 0.0), (0.58, 0.0))]):
        from pipelines.sim.effectors import push

        push(w, a, b)
        act = {"primitive": "push", "pose0": list(a), "pose1": list(b), "rotation": 0.0}
        f = sg.describe_step(w, act, None, before, before, k)
        f.frames = (10 * k, 10 * k + 10)
        facts.append(f)
        before = w.poses()
    r = pick_place(w, (0.7, -0.4), (0.7, -0.3))  # nothing there
    facts.append(sg.describe_step(w, {"primitive": "pick_place", "pose0": [0.7, -0.4], "pose1": [0.7, -0.3],
                                      "rotation": 0.0}, r.picked, before, before, 2))
    facts[-1].frames = (20, 25)
    goals = sg.subgoals_from_steps(facts)
    assert [(g.kind, g.text, g.steps, g.start, g.end) for g in goals] == [
        ("sweep_into", "sweep the red small block into the blue three-sided rectangle", [0, 1], 0, 20),
        ("no_op", "pick nothing at the top right of the table", [2], 20, 25)]
    assert goals[0].negative == "the red small block is not in the blue three-sided rectangle"
    assert sg.frame_labels(goals, 25) == [0] * 20 + [1] * 5
    with pytest.raises(ValueError, match="do not cover"):
        sg.frame_labels(goals, 26)


def test_regions_follow_the_top_image():
    from pipelines.sim.world import World

    w = World([])
    # image up = +x (far), image left = +y
    assert sg.region_name(w, (0.74, 0.45)) == "top left"
    assert sg.region_name(w, (0.74, -0.45)) == "top right"
    assert sg.region_name(w, (0.26, 0.0)) == "bottom"
    assert sg.region_name(w, (0.5, 0.0)) == "centre"
    assert sg.region_name(w, (0.5, 0.4)) == "left"


def test_the_stage_writes_the_same_bytes_whatever_the_hash_seed(tmp_path):
    """`python -m pipelines.demos` twice, under two different PYTHONHASHSEEDs: the whole LeRobot folder is
    byte-identical, metadata included (LeRobot keeps an episode's tasks as ``list(set(...))`` and merges
    stats over a set of keys; unpinned, two runs of one commit wrote different meta/ bytes and DVC saw a
    changed output). A hanoi episode has six distinct sub-instructions, so its task set has an order."""
    trees = []
    for seed in ("1", "2"):
        out = tmp_path / f"s{seed}"
        cmd = [sys.executable, "-m", "pipelines.demos", "suite=ravens", "demos.tasks=[towers_of_hanoi]",
               "demos.levels=[seen]", "demos.episodes=1", "demos.mcap_per_task=0", "demos.image_height=64",
               "demos.image_width=128", f"demos.out_dir={out / 'demos'}", f"demos.metrics={out / 'm.json'}",
               f"demos.headline={out / 'h.json'}"]
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300,
                           env={**os.environ, "PIPELINES_NO_PROGRESS": "1", "PYTHONHASHSEED": seed})
        assert r.returncode == 0, r.stderr[-2000:]
        trees.append(_tree_hash(out / "demos" / "lerobot"))
        episodes = pd.read_parquet(out / "demos" / "lerobot" / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
        assert len(episodes["tasks"].iloc[0]) >= 5
    assert trees[0] == trees[1]
