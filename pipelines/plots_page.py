"""Build ``.dvc/plots/offline.html``: the page template ``dvc plots show`` fills (``.dvc/config``:
``plots.html_template``), with Vega, Vega-Lite and vega-embed inlined so the page renders with no
network. DVC's own page loads these three scripts from a CDN (``dvc_render.vega.VegaRenderer.SCRIPTS``);
the template leaves DVC's script placeholder out, so nothing is fetched.

The scripts are the versions DVC's page names, from the npm registry (the packages' own ``build/*.min.js``,
BSD-3-Clause; their licences go to ``.dvc/plots/LICENSES.md``). Run once when DVC moves to other versions:

    python -m pipelines.plots_page            # npm pack into a temporary folder, then write the template
"""

from __future__ import annotations

import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from pipelines.config import ROOT

LIBS = (("vega", "5.20.2", "build/vega.min.js"), ("vega-lite", "5.2.0", "build/vega-lite.min.js"),
        ("vega-embed", "6.18.2", "build/vega-embed.min.js"))
OUT = ROOT / ".dvc" / "plots"

PAGE = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<!-- `dvc plots show` page template (.dvc/config: plots.html_template) with Vega, Vega-Lite and vega-embed
     inlined: the page needs no network. Written by `python -m pipelines.plots_page`; DVC fills in the
     refresh tag and the plots. -->
{refresh_tag}
<title>DVC plots (offline)</title>
@SCRIPTS@
<style>
  body { font-family: sans-serif; }
  table { border-spacing: 15px; }
  img { max-width: 640px; }
</style>
</head>
<body>
{plot_divs}
</body>
</html>
"""


def build(packages: Path) -> str:
    """The template, from ``packages/<name>/package/...`` (unpacked npm tarballs)."""
    scripts = []
    for name, version, path in LIBS:
        js = (packages / name / "package" / path).read_text(encoding="utf-8")
        if "</script" in js.lower():
            raise ValueError(f"{name}@{version} holds '</script': it cannot be inlined as it is")
        scripts.append(f"<script>/* {name}@{version} (BSD-3-Clause, see LICENSES.md beside this file) */\n{js}\n"
                       "</script>")
    return PAGE.replace("@SCRIPTS@", "\n".join(scripts))


def licences(packages: Path) -> str:
    parts = ["# Licences of the scripts inlined in offline.html\n"]
    for name, version, _ in LIBS:
        text = (packages / name / "package" / "LICENSE").read_text(encoding="utf-8").strip()
        parts.append(f"## {name} {version}\n\n```\n{text}\n```\n")
    return "\n".join(parts)


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        for name, version, _ in LIBS:
            subprocess.run(["npm", "pack", f"{name}@{version}", "--silent"], cwd=t, check=True,
                           stdout=subprocess.DEVNULL)
            tgz = next(t.glob(f"{name}-{version}.tgz"))
            with tarfile.open(tgz) as tf:
                tf.extractall(t / name, filter="data")
        OUT.mkdir(parents=True, exist_ok=True)
        (OUT / "offline.html").write_text(build(t), encoding="utf-8")
        (OUT / "LICENSES.md").write_text(licences(t), encoding="utf-8")
    print(f"wrote {OUT / 'offline.html'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
