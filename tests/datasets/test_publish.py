"""`python -m pipelines.publish`: dry-run folders and manifests; a push with no network / token fails
clearly and changes nothing local."""

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipelines import publish
from pipelines.datasets.demos import DemoWriter, record_oracle_episode
from pipelines.sim.world import WorldConfig
from pipelines.tasks.env import TabletopEnv

REFEXP_CARD = """---
license: cc-by-4.0
pretty_name: tiny refexp
configs:
- config_name: default
  data_files:
  - split: train
    path: data/train-*.parquet
---
# tiny refexp (test fixture)
"""


def _tree(path: Path) -> dict[str, str]:
    return {p.relative_to(path).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def demos_dir(tmp_path_factory):
    base = tmp_path_factory.mktemp("pub") / "demos"
    env = TabletopEnv("vima", "rotate", "L1", WorldConfig(image_height=64, image_width=128), segmentation=False,
                      render_assets=False)
    w = DemoWriter(base / "lerobot", fps=10, image_shape=(64, 128))
    for seed in (20000, 20001):
        w.add_episode(record_oracle_episode(env, seed))
    w.finalize()
    env.close()
    (base / "README.md").write_text("# data/demos: tiny test dataset\n\nTwo rotate episodes.\n")
    (base / "lerobot" / "images").mkdir()  # LeRobot's temporary frames folder: never uploaded
    (base / "lerobot" / "images" / "stale.png").write_bytes(b"png")
    return base / "lerobot"


@pytest.fixture(scope="module")
def refexp_dir(tmp_path_factory):
    import datasets as hf

    root = tmp_path_factory.mktemp("pub") / "refexp"
    rng = np.random.default_rng(0)
    rows = {"image": [rng.integers(0, 255, (32, 64, 3), dtype=np.uint8) for _ in range(4)],
            "ref_exp": ["the red block", "the blue bowl", "all red objects", "the object that can hold water"],
            "bbox": [[[1.0, 2.0, 10.0, 12.0]], [[5.0, 5.0, 20.0, 20.0]]] * 2}
    feats = hf.Features({"image": hf.Image(), "ref_exp": hf.Value("string"),
                         "bbox": hf.Sequence(hf.Sequence(hf.Value("float32")))})
    ds = hf.Dataset.from_dict(rows, features=feats)
    (root / "data").mkdir(parents=True)
    ds.to_parquet(str(root / "data" / "train-00000-of-00001.parquet"))
    hf.DatasetDict({"train": ds}).save_to_disk(str(root / "arrow"))
    (root / "README.md").write_text(REFEXP_CARD)
    (root / ".partial.tmp").write_text("left by an editor")
    return root


def _run(capsys, *argv) -> tuple[int, str, str]:
    rc = publish.main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_demos_dry_run_builds_the_lerobot_upload(demos_dir, tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    before = _tree(demos_dir.parent)
    rc, out, _ = _run(capsys, "demos", "--repo-id", "org/tiny-demos", "--path", str(demos_dir), "--dry-run",
                      "--out", str(tmp_path / "up"))
    assert rc == 0
    m = json.loads(out)
    up = tmp_path / "up"
    assert m["folder"] == str(up) and m["method"].startswith("lerobot")
    src = _tree(demos_dir)
    got = _tree(up)
    assert {f["path"]: f["sha256"] for f in m["files"]} == got
    assert m["total_bytes"] == sum(p.stat().st_size for p in up.rglob("*") if p.is_file())
    # every dataset file goes up unchanged, the temporary images do not, and the card is added
    assert {k: v for k, v in got.items() if k != "README.md"} == {k: v for k, v in src.items()
                                                                  if not k.startswith("images/")}
    assert "meta/subgoals.jsonl" in got and "videos/observation.images.top/chunk-000/file-000.mp4" in got
    card = (up / "README.md").read_text()
    assert card.startswith("---\n") and "LeRobot" in card and "org/tiny-demos" in card
    assert "Two rotate episodes." in card and '"total_episodes": 2' in card
    assert "- vima" in card and "- ravens" not in card  # tagged with the suite its episodes come from
    # the upload folder is itself a loadable dataset
    ds = LeRobotDataset("org/tiny-demos", root=up, video_backend="pyav")
    assert ds.num_episodes == 2 and ds[0]["task"].startswith("rotate the ")
    assert _tree(demos_dir.parent) == before


def test_refexp_dry_run_builds_the_parquet_upload(refexp_dir, tmp_path, capsys):
    import datasets as hf

    rc, out, _ = _run(capsys, "refexp", "--repo-id", "org/tiny-refexp", "--path", str(refexp_dir), "--dry-run",
                      "--out", str(tmp_path / "up"))
    assert rc == 0
    m = json.loads(out)
    assert [f["path"] for f in m["files"]] == ["README.md", "data/train-00000-of-00001.parquet"]
    assert m["method"] == "huggingface_hub upload_folder"
    up = tmp_path / "up"
    assert (up / "README.md").read_text() == REFEXP_CARD
    ds = hf.load_dataset("parquet", data_files={"train": str(up / "data" / "train-*.parquet")})
    assert ds["train"].num_rows == 4 and ds["train"][2]["ref_exp"] == "all red objects"
    assert ds["train"][0]["image"].size == (64, 32)


def test_a_dry_run_default_folder_and_a_busy_out(refexp_dir, tmp_path):
    m = publish.dry_run("refexp", "org/x", refexp_dir)
    assert Path(m["folder"]).is_dir() and m["n_files"] == 2
    shutil.rmtree(m["folder"])
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "f").write_text("x")
    with pytest.raises(FileExistsError, match="busy"):
        publish.dry_run("refexp", "org/x", refexp_dir, tmp_path / "busy")
    with pytest.raises(ValueError, match="inside the dataset"):
        publish.dry_run("refexp", "org/x", refexp_dir, refexp_dir / "upload")


@pytest.mark.parametrize("dataset", ["demos", "refexp"])
def test_offline_push_fails_clearly_and_changes_nothing(dataset, demos_dir, refexp_dir, capsys, monkeypatch):
    import huggingface_hub

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    path = demos_dir if dataset == "demos" else refexp_dir
    before = _tree(path.parent)
    rc, out, err = _run(capsys, dataset, "--repo-id", "org/x", "--path", str(path))
    assert rc == 1 and "offline mode (HF_HUB_OFFLINE=1)" in err and "nothing was uploaded" in err
    assert _tree(path.parent) == before


def test_a_push_without_a_token_fails_clearly(refexp_dir, capsys, monkeypatch):
    import huggingface_hub

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", False)
    monkeypatch.setattr(huggingface_hub, "get_token", lambda: None)
    rc, _, err = _run(capsys, "refexp", "--repo-id", "org/x", "--path", str(refexp_dir))
    assert rc == 1 and "no Hugging Face token" in err


@pytest.mark.parametrize("dataset", ["demos", "refexp"])
def test_a_push_with_no_network_fails_clearly_and_changes_nothing(dataset, demos_dir, refexp_dir, capsys,
                                                                  monkeypatch):
    """A token but no reachable Hub (a closed local port stands in for the network)."""
    import huggingface_hub

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", False)
    monkeypatch.setattr(huggingface_hub.constants, "ENDPOINT", "http://127.0.0.1:9")
    monkeypatch.setattr(huggingface_hub, "get_token", lambda: "hf_not_a_real_token")
    monkeypatch.setenv("HF_TOKEN", "hf_not_a_real_token")
    path = demos_dir if dataset == "demos" else refexp_dir
    before = _tree(path.parent)
    rc, _, err = _run(capsys, dataset, "--repo-id", "org/x", "--path", str(path))
    assert rc == 1 and "publish failed: push of" in err and "nothing local was changed" in err, err
    assert "Connect" in err or "onnection" in err, err
    assert _tree(path.parent) == before


def test_a_missing_or_broken_dataset_names_the_file(demos_dir, refexp_dir, tmp_path, capsys):
    rc, _, err = _run(capsys, "demos", "--repo-id", "org/x", "--path", str(tmp_path / "nope"), "--dry-run")
    assert rc == 2 and str(tmp_path / "nope") in err
    broken = tmp_path / "demos"
    shutil.copytree(demos_dir, broken)
    (broken / "meta" / "info.json").write_text("{")
    rc, _, err = _run(capsys, "demos", "--repo-id", "org/x", "--path", str(broken), "--dry-run")
    assert rc == 2 and str(broken / "meta" / "info.json") in err
    (broken / "meta" / "info.json").write_text((demos_dir / "meta" / "info.json").read_text())
    (broken / "meta" / "subgoals.jsonl").write_text("{broken\n")
    rc, _, err = _run(capsys, "demos", "--repo-id", "org/x", "--path", str(broken))
    assert rc == 2 and str(broken / "meta" / "subgoals.jsonl") in err
    card_less = tmp_path / "refexp"
    shutil.copytree(refexp_dir, card_less)
    (card_less / "README.md").write_text("# no YAML header\n")
    rc, _, err = _run(capsys, "refexp", "--repo-id", "org/x", "--path", str(card_less), "--dry-run")
    assert rc == 2 and str(card_less / "README.md") in err and "YAML header" in err
    rc, _, err = _run(capsys, "refexp", "--repo-id", "not-a-repo-id", "--path", str(refexp_dir), "--dry-run")
    assert rc == 2 and "ORG/NAME" in err
