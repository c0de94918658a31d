"""Configs compose, validate themselves, and params.yaml stays in sync with conf/."""

import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from pipelines.agents import make_agent
from pipelines.config import CONF_DIR, ROOT, compose, load_params, world_config

EXPERIMENTS = sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))
AGENTS = sorted(p.stem for p in (CONF_DIR / "agent").glob("*.yaml"))


@pytest.mark.parametrize("experiment", [None, *EXPERIMENTS])
def test_every_experiment_composes_and_instantiates(experiment):
    cfg = compose([] if experiment is None else [f"experiment={experiment}"])
    world_config(cfg)
    assert make_agent(cfg.agent).name == cfg.agent.name


@pytest.mark.parametrize("agent", AGENTS)
def test_every_agent_config_instantiates(agent):
    cfg = compose([f"agent={agent}"])
    if cfg.agent.get("prompt_images"):  # needs a language model: the offline default is refused, by name
        with pytest.raises(Exception, match="needs a language model"):
            make_agent(cfg.agent)
        return
    model = (cfg.agent.get("actor") or {}).get("model") if (cfg.agent.get("actor") or {}).get("kind") == "il" else None
    if model and not (ROOT / model / "config.json").exists():  # a trained model it needs, not made yet
        with pytest.raises(Exception, match="no trained actor"):
            make_agent(cfg.agent)
        return
    assert make_agent(cfg.agent).name == agent


def test_paper_experiment_sets_100_episodes():
    from pipelines.config import episodes_of

    cfg = compose(["experiment=paper"])
    assert episodes_of(cfg) == 100 and cfg.profile == "paper"
    assert episodes_of(compose(["experiment=paper", "suite=ravens"])) == 25


def test_episodes_come_from_the_suite_unless_given():
    """``eval.episodes: null`` takes the suite's count (ravens 25 per split: the MultiReAct paper's 50 per
    task); a given count wins; a suite without a count fails naming the field."""
    from pipelines import evaluate
    from pipelines.config import episodes_of, validate

    assert episodes_of(compose()) == 10 and episodes_of(compose(["suite=ravens"])) == 25
    assert episodes_of(compose(["suite=ravens", "eval.episodes=2"])) == 2
    seeds = {s for _, _, s in evaluate.selection(compose(["suite=ravens"]))}
    assert seeds == set(range(100000, 100025))
    with pytest.raises(ValueError, match=r"eval.episodes_per_suite.ravens is None"):
        validate(compose(["suite=ravens", "~eval.episodes_per_suite.ravens"]))
    with pytest.raises(ValueError, match=r"eval.episodes must be a positive integer or null"):
        validate(compose(["eval.episodes=true"]))


@pytest.mark.parametrize("override,match", [
    ("eval.episodes=0", "eval.episodes"),
    ("eval.tasks=[rotat]", "unknown task 'rotat'"),
    ("eval.levels=[L9]", "unknown level 'L9'"),
    ("sim.timestep=1.0", "timestep"),
    ("profile=huge", "profile"),
])
def test_bad_config_fails_early_naming_the_field(override, match):
    with pytest.raises(ValueError, match=match):
        compose([override])


def test_params_yaml_is_in_sync_with_conf():
    committed = OmegaConf.load(ROOT / "params.yaml")
    assert OmegaConf.to_container(committed) == OmegaConf.to_container(compose([])), \
        "params.yaml is stale: run `python -m pipelines.config > params.yaml`"


def test_load_params_applies_overrides(tmp_path: Path):
    p = tmp_path / "params.yaml"
    p.write_text(OmegaConf.to_yaml(compose([])))
    cfg = load_params(p, ["eval.episodes=3", "agent=oracle"])
    assert cfg.eval.episodes == 3 and cfg.agent.name == "oracle"
    with pytest.raises(ValueError, match="unknown option"):
        load_params(p, ["agent=nope"])
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_params(tmp_path / "missing.yaml")
    # Hydra's rules for keys: a typo fails and names the valid keys; + adds a key, ++ adds or overrides
    with pytest.raises(ValueError, match=r"no key 'eval.episodez'; eval has \[.*'episodes'"):
        load_params(p, ["eval.episodez=3"])
    with pytest.raises(ValueError, match="already exists"):
        load_params(p, ["+eval.episodes=3"])
    added = load_params(p, ["agent=multireact_cap", "++agent.captioner.names=free", "+agent.captioner.note=x",
                            "++eval.episodes=4"])
    assert added.agent.captioner.names == "free" and added.agent.captioner.note == "x" and added.eval.episodes == 4
    assert "+agent" not in added and "++agent" not in added


def test_cli_reports_bad_override_with_exit_code_2():
    r = subprocess.run([sys.executable, "-m", "pipelines.evaluate", "eval.tasks=[nope]"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2
    assert "unknown task 'nope'" in r.stderr


@pytest.mark.parametrize("experiment", ["default", "paper", "smoke"])
def test_model_configs_of_every_experiment_validate(experiment):
    """Each experiment's model sections build their dataclass configs (no weights are loaded)."""
    from omegaconf import OmegaConf

    from pipelines import train_captioner, train_gcmp, train_reward
    from pipelines.models.training import TrainConfig

    cfg = compose([] if experiment == "default" else [f"experiment={experiment}"])
    gm = train_gcmp.model_config(cfg)
    assert gm.answer_format == ("text" if experiment == "paper" else "location")
    assert train_captioner.model_config(cfg).frames == (6 if experiment == "paper" else 8)  # 8: hanoi has 7 moves
    assert train_reward.model_config(cfg).image_size == (128, 256)
    phases = [cfg.pretrain_vision.train, cfg.gcmp.base.train, cfg.gcmp.adapt.train, cfg.captioner.train,
              cfg.captioner.lora.train, cfg.reward.train, cfg.reward.lora.train]
    built = [TrainConfig.from_dict(OmegaConf.to_container(tc, resolve=True)) for tc in phases
             if tc.max_steps != 0]  # max_steps 0 skips a phase (the paper profile's base phases)
    assert len(built) >= 4
    if experiment == "smoke":
        assert all(t.max_steps <= 10 for t in built)


def test_params_group_option_keeps_its_overrides(tmp_path: Path):
    """`--params params.yaml suite=vima` keeps params' (overridden) vima suite; another suite loads its file."""
    p = tmp_path / "params.yaml"
    cfg = compose(["suite.heldout_textures=[granite]"])
    p.write_text(OmegaConf.to_yaml(cfg))
    same = load_params(p, ["suite=vima"])
    assert list(same.suite.heldout_textures) == ["granite"]
    other = load_params(p, ["suite=ravens"])
    assert other.suite.name == "ravens" and "splits" in other.suite


def test_training_stages_ask_for_the_active_openmp_policy_before_torch_loads():
    """stage_main(..., omp_wait_policy="ACTIVE") sets the policy in a fresh process (torch not loaded yet),
    pipelines.models' passive default does not override it, and a policy the user set wins."""
    import os
    import subprocess
    import sys

    code = ("import os, sys; from pipelines.config import stage_main\n"
            "def run(cfg):\n"
            "    import pipelines.models, torch\n"
            "    print('POLICY', os.environ.get('OMP_WAIT_POLICY'))\n"
            "    return {}\n"
            "sys.exit(stage_main(run, [], omp_wait_policy='ACTIVE'))\n")
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT)
    assert "POLICY ACTIVE" in out.stdout, out.stderr[-1500:]
    out = subprocess.run([sys.executable, "-c", code], env={**env, "OMP_WAIT_POLICY": "PASSIVE"},
                         capture_output=True, text=True, cwd=ROOT)
    assert "POLICY PASSIVE" in out.stdout, out.stderr[-1500:]
    for stage in ("pretrain_vision", "train_gcmp", "train_actor", "train_reward", "train_captioner"):
        assert 'omp_wait_policy="ACTIVE"' in (ROOT / "pipelines" / f"{stage}.py").read_text(), stage


def test_a_stage_run_as_a_program_pins_the_hash_seed(tmp_path):
    """stage_main re-runs a command under PYTHONHASHSEED=0, so a set of strings iterates in one order in
    every run; without it (the control, the same code outside stage_main) the order follows the seed."""
    import os
    import subprocess
    import sys

    from pipelines.config import ROOT

    words = "['put the red block', 'move the small disk', 'push the pile', 'align the rope', 'pack the shape']"
    order = f"' | '.join({{*{words}}})"
    staged = ("import os, sys\nfrom pipelines.config import stage_main\n"
              f"sys.exit(stage_main(lambda cfg: {{'hash_seed': os.environ['PYTHONHASHSEED'], 'order': {order}}}))")
    plain = f"print({order})"
    out: dict[str, list[str]] = {"staged": [], "plain": []}
    for seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        for kind, code in (("staged", staged), ("plain", plain)):
            r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True,
                               timeout=120)
            assert r.returncode == 0, r.stderr[-2000:]
            out[kind].append(r.stdout.strip().splitlines()[-1])
    assert out["plain"][0] != out["plain"][1]  # the control: the seed does change the order
    assert out["staged"][0] == out["staged"][1] and "hash_seed=0" in out["staged"][0]
