"""dvc.yaml's evaluation grid, the agent and suite configs and the report's inputs agree."""

from pathlib import Path

import yaml

from pipelines.config import ROOT
from pipelines.tasks import suites

DVC = yaml.safe_load((ROOT / "dvc.yaml").read_text())


def _grid() -> dict[str, dict]:
    return DVC["stages"]["evaluate"]["foreach"]


def _learned() -> dict[str, dict]:
    """Runs of agents that need trained models: evaluate_learned (one model each) and evaluate_multireact."""
    return {**DVC["stages"]["evaluate_learned"]["foreach"], **DVC["stages"]["evaluate_multireact"]["foreach"]}


def _needs_llm(agent: str) -> bool:
    cfg = yaml.safe_load((ROOT / "conf" / "agent" / f"{agent}.yaml").read_text())
    return bool(cfg.get("prompt_images"))


def test_grid_entries_name_their_suite_and_agent_and_exist():
    grid = _grid()
    assert grid, "the evaluate grid is empty"
    for key, item in grid.items():
        assert set(item) == {"suite", "agent"}, key
        assert key == f"{item['suite']}-{item['agent']}", f"stage name {key!r} must be <suite>-<agent>"
        assert (ROOT / "conf" / "agent" / f"{item['agent']}.yaml").exists(), key
        assert (ROOT / "conf" / "suite" / f"{item['suite']}.yaml").exists(), key
        assert item["suite"] in suites(), f"{key}: {item['suite']!r} is not a registered suite package"
    produced = [o for st in DVC["stages"].values() for o in st.get("outs", [])]
    for key, item in DVC["stages"]["evaluate_learned"]["foreach"].items():
        assert set(item) == {"suite", "agent", "model"} and key == f"{item['suite']}-{item['agent']}", key
        assert item["model"] in produced, f"{key}: no stage produces {item['model']}"
    mr = DVC["stages"]["evaluate_multireact"]
    for key, item in mr["foreach"].items():
        assert set(item) == {"suite", "agent"} and key == f"{item['suite']}-{item['agent']}", key
        cfg = yaml.safe_load((ROOT / "conf" / "agent" / f"{item['agent']}.yaml").read_text())
        used = [cfg["captioner"].get("model"), cfg["reward"].get("model"), cfg["actor"].get("model")]
        assert all(m in mr["do"]["deps"] and m in produced for m in used if m), (key, used)


def test_every_agent_config_and_every_suite_is_evaluated():
    grid = list(_grid().values()) + list(_learned().values())
    agents = {p.stem for p in (ROOT / "conf" / "agent").glob("*.yaml")}
    offline = {a for a in agents if not _needs_llm(a)}  # the rest need a language model: "not run" rows
    assert offline == {i["agent"] for i in grid}, "conf/agent/ and the evaluate grids disagree"
    assert agents - offline == {"ramp_multimodal"}
    assert set(suites()) == {i["suite"] for i in _grid().values()}, "a suite package has no evaluation in the DAG"
    assert all(any(i == {"suite": s, "agent": "oracle"} for i in _grid().values()) for s in suites())


def _runs() -> set[str]:
    """reports/eval/<suite>/<run> of every evaluate stage (grids, the enriched set, the sweep)."""
    runs = {f"{i['suite']}/{i['agent']}" for i in list(_grid().values()) + list(_learned().values())}
    runs.add("vima/ramp_enriched")
    sweep = DVC["stages"]["evaluate_sweep"]["foreach"].values()
    runs |= {f"vima/ramp_sweep_{i['method']}_lam{i['lam']}" for i in sweep}
    return runs


def test_report_reads_exactly_the_evaluation_outputs():
    """The report depends on the folder reports/eval as a whole; every evaluation writes under it, each
    run's three outputs are declared, and nothing else in the DAG writes there."""
    report = DVC["stages"]["report"]
    assert "reports/eval" in report["deps"]
    files = ("episodes.parquet", "keyframes", "traces", "metrics.json")
    outs = {f"reports/eval/{r}/{f}" for r in _runs() for f in files}
    declared = set()
    for st in _resolved_stages():
        declared |= {str(o.def_path) for o in st.outs if str(o.def_path).startswith("reports/eval/")}
    assert declared == outs
    for name in ("evaluate", "evaluate_learned"):
        stage = DVC["stages"][name]["do"]
        assert _out_paths(stage)[:4] == ["reports/eval/${item.suite}/${item.agent}/episodes.parquet",
                                         "reports/eval/${item.suite}/${item.agent}/keyframes",
                                         "reports/eval/${item.suite}/${item.agent}/traces",
                                         "reports/eval/${item.suite}/${item.agent}/metrics.json"]
        assert "suite=${item.suite}" in stage["cmd"] and "agent=${item.agent}" in stage["cmd"]
    for name in ("evaluate_sweep", "evaluate_enriched"):  # every evaluate stage declares the traces folder
        stage = DVC["stages"][name].get("do", DVC["stages"][name])
        assert any(str(o).endswith("/traces") for o in stage["outs"]), name
    sweep = DVC["stages"]["evaluate_sweep"]["do"]
    assert "agent.name=ramp_sweep_${item.method}_lam${item.lam}" in sweep["cmd"]
    assert _out_paths(sweep)[0] == "reports/eval/vima/ramp_sweep_${item.method}_lam${item.lam}/episodes.parquet"
    enriched = DVC["stages"]["evaluate_enriched"]
    assert "agent.name=ramp_enriched" in enriched["cmd"] and "data/enriched" in enriched["deps"]
    assert "data/enriched" in DVC["stages"]["enrich"]["outs"]
    assert {"reports/data/enriched.json", "reports/data/index.json"} <= set(report["deps"])
    assert "reports/index.html" in report["outs"]


def _out_paths(stage: dict) -> list[str]:
    return [next(iter(o)) if isinstance(o, dict) else o for o in stage.get("outs", [])]


def _resolved_stages():
    """dvc.yaml's stages as DVC resolves them (foreach expanded, ${...} filled in from params.yaml)."""
    from dvc.repo import Repo

    with Repo(str(ROOT)) as repo:
        return list(repo.index.stages)


def _skeleton(module: str, summary_runs: list[str]) -> dict:
    """The least detailed-metrics dict a stage's headline function accepts: every figure missing."""
    return {"suites": {"vima": {r: {"success_rate": None} for r in summary_runs}}} if module == "report" else {}


def _declared_headlines() -> list[tuple[str, list[str], object]]:
    """(stage, its declared metrics files, the Headline its command would write), for every stage run."""
    import importlib
    import shlex

    from pipelines.config import load_params

    stages = _resolved_stages()
    sweep_runs = [a.removeprefix("agent.name=") for s in stages if s.addressing.startswith("evaluate_sweep@")
                  for a in shlex.split(s.cmd) if a.startswith("agent.name=")]
    out = []
    for st in stages:
        if not st.metrics:
            continue
        argv = shlex.split(st.cmd)
        assert argv[:2] == ["python", "-m"] and argv[3:5] == ["--params", "params.yaml"], st.cmd
        module = importlib.import_module(argv[2])
        cfg = load_params(ROOT / "params.yaml", argv[5:])
        name = argv[2].rsplit(".", 1)[1]
        if name == "evaluate":
            detail = {"suite": cfg.suite.name, "agent": cfg.agent.name, "tasks": {}}
        else:
            detail = _skeleton(name, sweep_runs)
        fn = getattr(module, "dvc_headline", None) or module.headline
        out.append((st.addressing, [str(m.def_path) for m in st.metrics], fn(cfg, detail)))
    return out


def test_every_stage_declares_one_small_headline_and_the_dag_stays_within_budget():
    """What dvc.yaml declares under metrics: is exactly the file each command writes (its config and the
    command's overrides decide the path), at most 8 numbers each, at most 80 for the whole DAG (issue 13)."""
    from pipelines.headline import DAG_BUDGET, MAX_NUMBERS, check, flatten

    declared = _declared_headlines()
    assert len(declared) >= 20  # every stage and evaluation run but the six sweep runs
    names = []
    for stage, files, h in declared:
        assert files == [str(h.path)], f"{stage}: dvc.yaml declares {files}, the command writes {h.path}"
        assert files[0].startswith("reports/metrics/"), stage
        check(h)
        assert len(h.numbers) <= MAX_NUMBERS
        names += [f"{h.key}.{k}" for k in h.numbers]
    assert len(names) == len(set(names)), "two stages write the same metric name"
    assert len(names) <= DAG_BUDGET, f"{len(names)} headline numbers, budget {DAG_BUDGET}"
    # the names DVC shows: no file path needed to tell them apart, and short enough for a terminal
    assert all(len(n) <= 40 for n in names), [n for n in names if len(n) > 40]
    assert flatten({"vima": {"ramp": {"L1": 1}}}) == {"vima.ramp.L1": 1}
    sweeps = [s for s in _resolved_stages() if s.addressing.startswith("evaluate_sweep@")]
    assert sweeps and not any(s.metrics for s in sweeps)  # the report's headline carries them
    report = next(h for s, _, h in declared if s == "report")
    assert len(report.numbers) == len(sweeps)


def test_the_sweep_names_parse_back_into_scorer_and_lambda():
    from pipelines.paper_tables import SWEEP
    from pipelines.planning.retrieval import SCORERS

    for item in DVC["stages"]["evaluate_sweep"]["foreach"].values():
        m = SWEEP.match(f"ramp_sweep_{item['method']}_lam{item['lam']}")
        assert m and m["method"] == item["method"] and float(m["lam"]) == float(item["lam"])
        assert item["method"] in SCORERS and 0 <= float(item["lam"]) <= 1


def test_every_suite_has_demonstrations_in_the_dag():
    cmds = [str(s.get("cmd", "")) for s in DVC["stages"].values()]
    demos = [c for c in cmds if "pipelines.demos" in c]
    for s in suites():
        if s == "vima":  # the default suite of params.yaml
            assert any("suite=" not in c for c in demos)
        else:
            assert any(f"suite={s}" in c for c in demos), f"no demos stage records suite {s}"
    assert Path(ROOT / "conf" / "suite" / "ravens.yaml").exists()
