"""dvc.yaml's evaluation grid, the agent and suite configs and the report's inputs agree."""

from pathlib import Path

import yaml

from pipelines.config import ROOT
from pipelines.tasks import suites

DVC = yaml.safe_load((ROOT / "dvc.yaml").read_text())


def _grid() -> dict[str, dict]:
    return DVC["stages"]["evaluate"]["foreach"]


def test_grid_entries_name_their_suite_and_agent_and_exist():
    grid = _grid()
    assert grid, "the evaluate grid is empty"
    for key, item in grid.items():
        assert set(item) == {"suite", "agent"}, key
        assert key == f"{item['suite']}-{item['agent']}", f"stage name {key!r} must be <suite>-<agent>"
        assert (ROOT / "conf" / "agent" / f"{item['agent']}.yaml").exists(), key
        assert (ROOT / "conf" / "suite" / f"{item['suite']}.yaml").exists(), key
        assert item["suite"] in suites(), f"{key}: {item['suite']!r} is not a registered suite package"


def test_every_agent_config_and_every_suite_is_evaluated():
    grid = _grid().values()
    agents = {p.stem for p in (ROOT / "conf" / "agent").glob("*.yaml")}
    assert agents == {i["agent"] for i in grid}, "conf/agent/ and the evaluate grid disagree"
    assert set(suites()) == {i["suite"] for i in grid}, "a suite package has no evaluation in the DAG"
    assert all(any(i == {"suite": s, "agent": "oracle"} for i in grid) for s in suites())


def test_report_reads_exactly_the_grid_outputs():
    outs = {f"reports/eval/{i['suite']}/{i['agent']}/{f}" for i in _grid().values()
            for f in ("episodes.parquet", "keyframes")}
    deps = {d for d in DVC["stages"]["report"]["deps"] if str(d).startswith("reports/eval/")}
    assert deps == outs
    stage = DVC["stages"]["evaluate"]["do"]
    assert stage["outs"] == ["reports/eval/${item.suite}/${item.agent}/episodes.parquet",
                             "reports/eval/${item.suite}/${item.agent}/keyframes"]
    assert "reports/index.html" in DVC["stages"]["report"]["outs"]
    assert "suite=${item.suite}" in stage["cmd"] and "agent=${item.agent}" in stage["cmd"]


def test_every_suite_has_demonstrations_in_the_dag():
    cmds = [str(s.get("cmd", "")) for s in DVC["stages"].values()]
    demos = [c for c in cmds if "pipelines.demos" in c]
    for s in suites():
        if s == "vima":  # the default suite of params.yaml
            assert any("suite=" not in c for c in demos)
        else:
            assert any(f"suite={s}" in c for c in demos), f"no demos stage records suite {s}"
    assert Path(ROOT / "conf" / "suite" / "ravens.yaml").exists()
