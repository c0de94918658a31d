"""`dvc plots show` with the project's page template renders with no network (headless Chromium), and
DVC's default page (Vega from a CDN) does not: the check can tell them apart. A tiny repository with one
CSV curve (``linear`` template, as dvc.yaml's) and one image plot; the whole DAG's page is checked by
tests/test_dvc_smoke.py (slow)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipelines.config import ROOT

BIN = Path(sys.executable).parent
DVC = shutil.which("dvc", path=str(BIN)) or shutil.which("dvc")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (.ci/setup.sh installs it)"),
              pytest.mark.skipif(DVC is None, reason="dvc is not installed")]


def _run(cwd: Path, *args: str) -> str:
    p = subprocess.run(list(args), cwd=cwd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, f"{args}: {p.stdout[-2000:]} {p.stderr[-2000:]}"
    return p.stdout


def _dom(page: Path) -> str:
    """The page's DOM after its scripts ran, with every host name unresolvable (no network)."""
    return _run(page.parent, CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=15000",
                "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost", "--dump-dom", page.as_uri())


@pytest.fixture
def tiny(tmp_path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = tmp_path / "r"
    r.mkdir()
    _run(r, "git", "init", "-q")
    _run(r, DVC, "init", "-q")
    (r / ".dvc" / "plots").mkdir()
    shutil.copy(ROOT / ".dvc" / "plots" / "offline.html", r / ".dvc" / "plots" / "offline.html")
    (r / "curves").mkdir()
    rows = "".join(f"{s},{1 / (1 + s):.4f}\n" for s in range(0, 50, 5))
    (r / "curves" / "train.csv").write_text("step,loss\n" + rows)
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [1, 0])
    fig.savefig(r / "curves" / "curve.png")
    plt.close(fig)
    (r / "dvc.yaml").write_text("plots:\n  - curves/curve.png\n  - training loss:\n      template: linear\n"
                                "      x: step\n      y:\n        curves/train.csv: loss\n")
    return r


def test_the_offline_template_draws_the_curves_without_network(tiny):
    _run(tiny, DVC, "config", "plots.html_template", "plots/offline.html")  # as the project's .dvc/config
    _run(tiny, DVC, "plots", "show", "-o", "out")
    html = (tiny / "out" / "index.html").read_text()
    assert "<script src=" not in html and "vegaEmbed(" in html
    dom = _dom(tiny / "out" / "index.html")
    assert 'class="marks"' in dom  # vega-embed drew the CSV curve
    img = [line for line in dom.splitlines() if "<img" in line]
    assert img and "curve.png" in "".join(img)


def test_dvcs_default_page_draws_nothing_without_network(tiny):
    _run(tiny, DVC, "plots", "show", "-o", "out")
    html = (tiny / "out" / "index.html").read_text()
    assert "cdn.jsdelivr.net" in html
    assert 'class="marks"' not in _dom(tiny / "out" / "index.html")


def test_the_project_points_dvc_at_the_offline_template():
    config = (ROOT / ".dvc" / "config").read_text()
    assert "html_template = plots/offline.html" in config
    page = (ROOT / ".dvc" / "plots" / "offline.html").read_text()
    assert "{plot_divs}" in page and "{scripts}" not in page and "<script src=" not in page
