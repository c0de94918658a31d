"""DVC as its users use it, over the smoke experiment in a fresh clone (slow: ~15 min on 2 cores).

After ``dvc repro`` the workspace is clean; one parameter dirties only its stage and what depends on
it; ``dvc exp show --only-changed`` shows a one-key experiment's parameters and metrics whole in 160
columns; the headline metrics are the declared ones; ``dvc plots show`` renders with no network
(headless Chromium); a sweep goes through DVC's own queue (``dvc exp run --queue`` + ``dvc queue start -j 2``).

The clone is of the committed HEAD (uncommitted edits are not in it).
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipelines.config import ROOT

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent
DVC = shutil.which("dvc", path=str(BIN)) or shutil.which("dvc")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
SMOKE = ["-S", "experiment=smoke"]  # DVC recomposes params.yaml from conf/: the smoke budgets ride along


def _env(**extra: str) -> dict:
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", MUJOCO_GL=os.environ.get(
        "MUJOCO_GL", "egl"), PIPELINES_NO_PROGRESS="1", DVC_NO_ANALYTICS="1")
    env.update(extra)
    return env


def sh(repo: Path, *args: str, check: bool = True, timeout: int = 3600, **env: str) -> subprocess.CompletedProcess:
    p = subprocess.run(list(args), cwd=repo, env=_env(**env), capture_output=True, text=True, timeout=timeout)
    if check and p.returncode:
        raise AssertionError(f"{' '.join(args)} exited {p.returncode}:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


def status(repo: Path) -> dict:
    return json.loads(sh(repo, DVC, "status", "--json").stdout or "{}")


@pytest.fixture(scope="module")
def repo(tmp_path_factory) -> Path:
    """A clone of HEAD with the smoke DAG reproduced and committed as the baseline."""
    if DVC is None:
        pytest.skip("dvc is not installed")
    r = tmp_path_factory.mktemp("dvc") / "repo"
    sh(ROOT, "git", "clone", "-q", str(ROOT), str(r))
    sh(r, "git", "config", "user.email", "test@example.com")
    sh(r, "git", "config", "user.name", "test")
    (r / "params.yaml").write_text(sh(r, sys.executable, "-m", "pipelines.config", "experiment=smoke").stdout)
    sh(r, DVC, "repro")
    sh(r, "git", "add", "params.yaml", "dvc.lock", "reports/metrics")
    sh(r, "git", "commit", "-qm", "smoke baseline")
    return r


def test_repro_leaves_a_clean_workspace(repo):
    assert status(repo) == {}
    assert sh(repo, "git", "status", "--porcelain").stdout == ""  # headline files committed, nothing else left


def test_one_parameter_dirties_only_its_stage_and_its_dependants(repo):
    """`dvc status` names the stages whose own dependencies changed (their dependants follow when
    `dvc repro` changes their inputs: the one-key experiment below reruns exactly one stage)."""
    params = repo / "params.yaml"
    base = params.read_text()
    stages = _stage_names(repo)
    sweeps = {s for s in stages if s.startswith("evaluate_sweep@")}
    grid = {s for s in stages if s.startswith(("evaluate@", "evaluate_learned@", "evaluate_multireact@"))} | {
        "evaluate_enriched", "enrich"}
    head, tail = base.split("\nreward:\n", 1)
    reward = head + "\nreward:\n" + tail.replace("    max_steps: 10\n", "    max_steps: 20\n", 1)
    cases = (("reward.train.max_steps", reward, {"train_reward"}),
             ("sweep.episodes", base.replace("sweep:\n  episodes: 1\n", "sweep:\n  episodes: 2\n"), sweeps),
             ("eval.episodes", base.replace("eval:\n  episodes: 1\n", "eval:\n  episodes: 2\n"), grid))
    try:
        for key, text, expect in cases:
            assert text != base, key
            params.write_text(text)
            assert set(status(repo)) == expect, key
        params.write_text(base)
        assert status(repo) == {}
    finally:
        params.write_text(base)


def _stage_names(repo: Path) -> list[str]:
    return [line.split()[0] for line in sh(repo, DVC, "stage", "list").stdout.splitlines() if line.strip()]


def test_headline_metrics_are_the_declared_few(repo):
    from pipelines.headline import DAG_BUDGET, flatten

    shown = json.loads(sh(repo, DVC, "metrics", "show", "--json").stdout)
    files = next(iter(shown.values()))["data"]  # the workspace
    from dvc.repo import Repo

    with Repo(str(repo)) as r:
        declared = {str(m.def_path) for st in r.index.stages for m in st.metrics}
    assert set(files) == declared and len(declared) >= 30  # every stage run but the sweep's writes one
    assert all(p.startswith("reports/metrics/") for p in files)
    written = {k: v for p in files for k, v in flatten(json.loads((repo / p).read_text())).items()}
    assert 2 * len(files) <= len(written) <= DAG_BUDGET
    # DVC shows every number and leaves out exactly the nulls: a figure a stage could not measure at this size
    # (the smoke experiment has no held-out ravens demos, no held-out actor steps, no L4 for the enriched set)
    numbers = {k: v for d in files.values() for k, v in flatten(d["data"]).items()}
    assert set(numbers) == {k for k, v in written.items() if v is not None}
    assert len(numbers) >= len(written) - 8, sorted(set(written) - set(numbers))
    assert all(isinstance(v, int | float) for v in numbers.values())


def _exp_show_lines(repo: Path) -> list[str]:
    out = sh(repo, DVC, "exp", "show", "--only-changed", "--no-pager", COLUMNS="160", LINES="60").stdout
    return out.splitlines()


def _dependants(repo: Path, stage: str) -> set[str]:
    """Every stage downstream of ``stage`` in DVC's own graph (its edges point from a stage to what it needs)."""
    import networkx as nx
    from dvc.repo import Repo

    with Repo(str(repo)) as r:
        g = r.index.graph
        node = next(s for s in g if getattr(s, "name", None) == stage)
        return {s.name for s in nx.ancestors(g, node)}


def _dep_paths(repo: Path) -> set[str]:
    from dvc.repo import Repo

    with Repo(str(repo)) as r:
        return {str(d.def_path) for st in r.index.stages for d in st.deps}


def test_one_key_experiment_reads_whole_in_a_160_column_terminal(repo):
    """A one-key model experiment reruns its stage and exactly what depends on it; in 160 columns
    `dvc exp show --only-changed` shows every changed parameter and metric whole (header and every
    value). DVC folds the trailing dependency-hash columns (38-character md5s of `models/reward`,
    `reports/eval`) into one "…" column when they do not fit: that is the only ellipsis allowed."""
    ran = sh(repo, DVC, "exp", "run", *SMOKE, "-S", "reward.train.max_steps=20", "--name", "reward20").stdout
    stages = re.findall(r"Running stage '([^']+)'", ran)
    assert stages[:1] == ["train_reward"], ran
    assert set(stages) == {"train_reward"} | _dependants(repo, "train_reward"), ran  # it and its dependants only
    lines = _exp_show_lines(repo)
    text = "\n".join(lines)
    assert max(len(line) for line in lines) <= 160, text
    assert not re.search(r"…\S|\S…", text), text  # no header or value cut short; only a folded column
    rows = list(csv.DictReader(io.StringIO(sh(repo, DVC, "exp", "show", "--only-changed", "--csv").stdout)))
    deps = _dep_paths(repo)
    shown = [c for c in rows[0] if c not in deps and c not in ("Experiment", "rev", "typ", "Created", "State",
                                                                  "Executor")]
    assert "reward.train.max_steps" in shown and "reward.agreement" in shown, shown
    for col in shown:
        assert col in text, (col, text)
    for row in rows:
        name = row["Experiment"] or row["rev"]
        line = next(ln for ln in lines if re.search(rf"(^|[\s\[]){re.escape(name)}($|[\s\]])", ln))
        cells = line.split()
        for col in shown:
            if row[col] not in ("", "-"):
                assert row[col] in cells, (name, col, row[col], line)
    diff = sh(repo, DVC, "metrics", "diff", "HEAD", "reward20").stdout
    assert "reward.agreement" in diff or "reward.ood_agreement" in diff or diff.strip() == "", diff


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (.ci/setup.sh installs it as root)")
def test_plots_show_renders_offline_in_headless_chromium(repo):
    out = repo / "dvc_plots_test"
    sh(repo, DVC, "plots", "show", "-o", str(out))
    page = out / "index.html"
    html = page.read_text()
    assert "cdn.jsdelivr" not in html and "<script src=" not in html
    # the page's own <img> tags (the inlined Vega library holds '<img src="${...}"' templates of its own)
    images = re.findall(r'<img src="([^"]+)"', re.sub(r"<script\b.*?</script>", "", html, flags=re.S))
    assert len(images) >= 4 + 1  # four learning-curve PNGs + the heat maps
    for src in images:
        assert (out / src).is_file() or src.startswith("data:"), src
    n_vega = html.count("vegaEmbed(")
    assert n_vega >= 5  # training loss + four held-out curves
    dom = _rendered_dom(page)
    # vega-embed draws each spec into a canvas (or svg); with the CDN page nothing would be drawn offline
    assert dom.count('class="marks"') >= n_vega, dom[:2000]
    # every plot is found at both revisions of a comparison (the one-key experiment above made reward20)
    diff = json.loads(sh(repo, DVC, "plots", "diff", "HEAD", "reward20", "--json").stdout)
    assert not diff.get("errors"), diff.get("errors")
    both = {rev for name, entries in diff["data"].items() for e in entries for rev in e.get("revisions", [])}
    assert {"HEAD", "reward20"} <= both, both


def _rendered_dom(page: Path) -> str:
    p = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=15000",
                        "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost",  # no network at all
                        "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr[-2000:]
    return p.stdout


def test_a_sweep_runs_on_dvcs_queue_and_reads_back_with_exp_show(repo):
    """Two queued experiments (RAMP's lambda) run by DVC's own queue, two workers; only the ramp
    evaluation is the target, so each costs seconds at smoke size. Queued from a clean workspace (the
    baseline's params, lock and outputs), as README says: a queued run starts from the workspace."""
    sh(repo, "git", "checkout", "--", ".")  # an earlier test left reward20's results in the workspace
    sh(repo, DVC, "checkout", "--force")
    # neither brings back an uncached output (an evaluation's metrics.json was one until 869fdfb): whatever
    # is left dirty must be the reward's dependants, and its stages rerun (seconds here; nothing now)
    dirty = status(repo)
    assert set(dirty) <= {"report"} | _dependants(repo, "train_reward"), dirty
    sh(repo, DVC, "repro")
    assert status(repo) == {}
    for lam in ("0.5", "1"):
        sh(repo, DVC, "exp", "run", "--queue", *SMOKE, "-S", f"retrieval.lam={lam}", "--name", f"lam{lam}",
           "evaluate@vima-ramp")
    sh(repo, DVC, "queue", "start", "-j", "2")
    deadline = time.time() + 1200
    while time.time() < deadline:
        q = sh(repo, DVC, "queue", "status").stdout
        if not re.search(r"\b(Queued|Running)\b", q):
            break
        time.sleep(10)
    assert "Failed" not in q, q + sh(repo, DVC, "queue", "logs", "lam1", check=False).stdout[-3000:]
    rows = json.loads(sh(repo, DVC, "exp", "show", "--json").stdout)
    found = {}
    for commit in rows:
        for exp in commit.get("experiments") or []:
            for rev in exp.get("revs", []):  # DVC 3: the name is on the experiment and its revision
                name = rev.get("name") or exp.get("name")
                data = rev.get("data") or {}
                if name in ("lam0.5", "lam1"):
                    m = data["metrics"]["reports/metrics/eval/vima-ramp.json"]["data"]["vima"]["ramp"]
                    found[name] = (data["params"]["params.yaml"]["data"]["retrieval"]["lam"], m)
    assert set(found) == {"lam0.5", "lam1"}, rows
    base = next(c for c in rows if c.get("rev") not in (None, "workspace"))["data"]["metrics"]
    for name in found:  # each started from the baseline: the reward model (not retrained) is the baseline's
        rev = next(r for c in rows for e in c.get("experiments") or [] for r in e["revs"]
                   if (r.get("name") or e.get("name")) == name)
        assert rev["data"]["metrics"]["reports/metrics/reward.json"] == base["reports/metrics/reward.json"], name
    assert found["lam0.5"][0] == 0.5 and found["lam1"][0] == 1
    assert set(found["lam1"][1]) == {"avg", "L4"}
