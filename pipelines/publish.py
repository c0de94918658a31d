"""Publish a dataset to the Hugging Face Hub: ``demos`` through LeRobot's own ``push_to_hub``,
``refexp`` through ``huggingface_hub.upload_folder``; each with its dataset card.

``--dry-run`` builds the exact folder that would be uploaded (``--out DIR``, default a new
temporary folder) and prints its manifest as JSON (path, bytes, sha256 of every file). For
``demos`` that is the LeRobot root without ``images/`` (LeRobot's own ignore list) plus the
``README.md`` card LeRobot generates (``create_lerobot_dataset_card`` with the stage README as
description); for ``refexp`` it is ``data/refexp`` without ``arrow/`` (the ``save_to_disk``
copy; the Hub reads the parquet shards) and without hidden files, its ``README.md`` being the
card the stage wrote.

A real push needs a token (``hf auth login`` or ``HF_TOKEN``) and the network. Without
them, or with ``HF_HUB_OFFLINE=1``, it fails before uploading anything with a message that says
why (exit status 1); it never writes into the dataset folder. A missing or broken dataset
exits with status 2 and names the file.

Commands:
    python -m pipelines.publish demos --repo-id ORG/vima-demos --dry-run
    python -m pipelines.publish refexp --repo-id ORG/vima-refexp --dry-run --out /tmp/refexp-upload
    python -m pipelines.publish demos --repo-id ORG/vima-demos            # needs a token + network
    python -m pipelines.publish refexp --repo-id ORG/vima-refexp --path data/refexp --private

Example:
    >>> import pathlib, tempfile
    >>> src = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (src / "README.md").write_text("---\\nlicense: cc-by-4.0\\n---\\n# tiny\\n")
    >>> (src / "data").mkdir(); _ = (src / "data" / "train-00000-of-00001.parquet").write_bytes(b"PAR1")
    >>> m = dry_run("refexp", "org/tiny", src, pathlib.Path(tempfile.mkdtemp()) / "upload")
    >>> [f["path"] for f in m["files"]]
    ['README.md', 'data/train-00000-of-00001.parquet']
"""

from __future__ import annotations

import argparse
import fnmatch
import hashlib
import json
import shutil
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

DATASETS = ("demos", "refexp")
LICENSE = {"demos": "apache-2.0"}  # refexp: the licence in its own card
TAGS = {"demos": ["pipelines", "tabletop", "mujoco", "sub-instructions"]}  # + the dataset's suites


def demos_tags(path: Path) -> list[str]:
    """The demos' tags: the common ones plus every suite its episodes come from (vima, ravens)."""
    from pipelines.datasets.demos import read_sidecar

    try:
        suites = sorted({str(row.get("suite")) for row in read_sidecar(path) if row.get("suite")})
    except (FileNotFoundError, ValueError):
        suites = []
    return TAGS["demos"][:1] + suites + TAGS["demos"][1:]
#: what each upload leaves out (fnmatch patterns on posix paths relative to the dataset folder, as
#: huggingface_hub matches them): LeRobot's push skips images/ (and the Hub client .git / its cache)
IGNORE = {"demos": ["images/*", ".git/*", ".cache/huggingface/*"], "refexp": ["arrow/*", ".*", "**/.*"]}


class PublishError(RuntimeError):
    """A push that could not happen (offline, no token, network or Hub error)."""


def _ignored(rel: str, dataset: str) -> bool:
    return any(fnmatch.fnmatch(rel, pat) for pat in IGNORE[dataset])


def default_path(dataset: str) -> Path:
    """Where the DAG writes ``dataset`` (from the composed config)."""
    from pipelines.config import ROOT, compose

    cfg = compose([])
    p = Path(cfg.demos.out_dir) / "lerobot" if dataset == "demos" else Path(cfg.refexp.out_dir)
    return p if p.is_absolute() else ROOT / p


def check_dataset(dataset: str, path: Path) -> None:
    """Fail (naming the file) unless ``path`` holds a complete ``dataset``."""
    if dataset not in DATASETS:
        raise ValueError(f"unknown dataset {dataset!r}; valid: {list(DATASETS)}")
    if not path.is_dir():
        raise FileNotFoundError(f"{path} does not exist (build it first: dvc repro {dataset})")
    if dataset == "demos":
        info = path / "meta" / "info.json"
        if not info.exists():
            raise FileNotFoundError(f"{info} does not exist: {path} is not a LeRobot dataset")
        try:
            json.loads(info.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{info}: corrupted JSON ({exc})") from None
        from pipelines.datasets.demos import read_sidecar

        read_sidecar(path)
    else:
        card = path / "README.md"
        if not card.exists():
            raise FileNotFoundError(f"{card} does not exist: the refexp dataset has no card")
        if not card.read_text().startswith("---\n"):
            raise ValueError(f"{card}: the dataset card has no YAML header")
        if not any(p.suffix == ".parquet" for p in path.rglob("*.parquet")):
            raise FileNotFoundError(f"{path} holds no parquet shard")


def _description(path: Path) -> str:
    """The demos stage README (beside the LeRobot root) as the card's description."""
    readme = path.parent / "README.md"
    return readme.read_text() if readme.exists() else "Oracle demonstrations recorded by pipelines.demos."


def demos_card(path: Path, repo_id: str) -> str:
    """The README.md LeRobot's push_to_hub would upload for the demos at ``path``."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.datasets.utils import create_lerobot_dataset_card

    meta = LeRobotDatasetMetadata(repo_id, root=path)
    card = create_lerobot_dataset_card(tags=demos_tags(path), dataset_info=meta.info, license=LICENSE["demos"],
                                       repo_id=repo_id, dataset_description=_description(path))
    return str(card.content)


def upload_files(dataset: str, path: Path) -> list[str]:
    """Relative paths of the files of ``path`` that the upload sends, sorted."""
    return sorted(p.relative_to(path).as_posix() for p in path.rglob("*")
                  if p.is_file() and not _ignored(p.relative_to(path).as_posix(), dataset))


def manifest(folder: Path) -> list[dict[str, Any]]:
    """Path, bytes and sha256 of every file under ``folder``, sorted by path."""
    out = []
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            out.append({"path": p.relative_to(folder).as_posix(), "bytes": p.stat().st_size,
                        "sha256": hashlib.sha256(p.read_bytes()).hexdigest()})
    return out


def dry_run(dataset: str, repo_id: str, path: Path, out: Path | None = None) -> dict[str, Any]:
    """Build the folder an upload of ``dataset`` would send, at ``out`` (must not exist or be
    empty; default: a new temporary folder); returns the manifest."""
    path = Path(path)
    check_dataset(dataset, path)
    _check_repo_id(repo_id)
    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix=f"publish-{dataset}-"))
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} is not empty (the dry run builds the upload folder there)")
    if out.resolve().is_relative_to(path.resolve()):
        raise ValueError(f"--out {out} lies inside the dataset {path}: nothing may be written there")
    out.mkdir(parents=True, exist_ok=True)
    for rel in upload_files(dataset, path):
        dst = out / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path / rel, dst)
    if dataset == "demos":  # LeRobot uploads the folder, then pushes its generated card over README.md
        (out / "README.md").write_text(demos_card(path, repo_id))
    files = manifest(out)
    return {"dataset": dataset, "repo_id": repo_id, "source": str(path), "folder": str(out),
            "method": "lerobot LeRobotDataset.push_to_hub" if dataset == "demos" else "huggingface_hub upload_folder",
            "n_files": len(files), "total_bytes": sum(f["bytes"] for f in files), "files": files}


def _check_repo_id(repo_id: str) -> None:
    parts = repo_id.split("/")
    if len(parts) != 2 or not all(parts) or any(c.isspace() for c in repo_id):
        raise ValueError(f"--repo-id must look like ORG/NAME, got {repo_id!r}")


def _preflight() -> str:
    """The token to push with, or PublishError saying why a push cannot happen here."""
    from huggingface_hub import constants, get_token

    if constants.HF_HUB_OFFLINE:
        raise PublishError("offline mode (HF_HUB_OFFLINE=1): nothing was uploaded; unset it to push, "
                           "or use --dry-run to build the upload folder")
    token = get_token()
    if not token:
        raise PublishError("no Hugging Face token: run `hf auth login` or set HF_TOKEN "
                           "(nothing was uploaded; --dry-run needs none)")
    return token


def push(dataset: str, repo_id: str, path: Path, private: bool | None = None, branch: str | None = None) -> str:
    """Upload ``dataset`` at ``path`` to the Hub dataset repo ``repo_id``; returns its URL.

    Raises PublishError (offline, no token, network or Hub failure) having changed nothing local.
    """
    path = Path(path)
    check_dataset(dataset, path)
    _check_repo_id(repo_id)
    token = _preflight()
    try:
        if dataset == "demos":
            from lerobot.datasets.lerobot_dataset import LeRobotDataset

            ds = LeRobotDataset(repo_id, root=path, video_backend="pyav")
            ds.push_to_hub(branch=branch, tags=demos_tags(path), license=LICENSE["demos"], private=private,
                           dataset_description=_description(path))
        else:
            from huggingface_hub import HfApi

            api = HfApi(token=token)
            api.create_repo(repo_id=repo_id, repo_type="dataset", private=private, exist_ok=True)
            if branch:
                api.create_branch(repo_id=repo_id, branch=branch, repo_type="dataset", exist_ok=True)
            api.upload_folder(repo_id=repo_id, folder_path=str(path), repo_type="dataset", revision=branch,
                              ignore_patterns=IGNORE["refexp"],
                              commit_message="Upload refexp triplets (pipelines.publish)")
    except PublishError:
        raise
    except Exception as exc:  # noqa: BLE001 - network / HTTP / auth errors come in many types
        raise PublishError(f"push of {path} to https://huggingface.co/datasets/{repo_id} failed: "
                           f"{type(exc).__name__}: {exc}. Check the network and that the token may write "
                           f"to {repo_id.split('/')[0]}; nothing local was changed") from exc
    return f"https://huggingface.co/datasets/{repo_id}"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipelines.publish", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", choices=DATASETS)
    ap.add_argument("--repo-id", required=True, help="the Hub dataset repo, ORG/NAME")
    ap.add_argument("--path", type=Path, default=None, help="dataset folder (default: where the DAG writes it)")
    ap.add_argument("--dry-run", action="store_true", help="build the upload folder and print its manifest")
    ap.add_argument("--out", type=Path, default=None, help="with --dry-run: where to build the folder")
    ap.add_argument("--private", action="store_true", default=None, help="create the repo private")
    ap.add_argument("--branch", default=None, help="push to this branch (created if missing)")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    path = args.path if args.path is not None else default_path(args.dataset)
    try:
        if args.dry_run:
            print(json.dumps(dry_run(args.dataset, args.repo_id, path, args.out), indent=1))
            return 0
        url = push(args.dataset, args.repo_id, path, args.private, args.branch)
    except PublishError as exc:
        print(f"publish failed: {exc}", file=sys.stderr)
        return 1
    except (FileNotFoundError, FileExistsError, ValueError) as exc:
        print(f"publish: {exc}", file=sys.stderr)
        return 2
    print(f"pushed {path} to {url}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
