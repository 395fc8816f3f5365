"""Training and evaluation pipeline and the `lasp` detector plugin, on a small generated world:
clip sampling, TrainConfig, the `lasp train` / `lasp eval` commands (subprocesses), resume,
and the plugin's memory across frames and scenes."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers.world import make_world

from lasp.shared.data.reader import Dataset
from lasp.shared.geometry import invert_pose
from lasp.shared.model import tiny_config
from lasp.shared.training import ClipSampler, IntervalConfig, TrainConfig, TrainConfigError
from lasp.shared.training.loop import lr_factor
from lasp.shared.training.recipe import RECIPE_FIELDS, RecipeConfig, tiny_recipe
from lasp.shared.training.sampling import step_rng

FRAME_MS = 1000.0 / 12


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_world(tmp_path_factory.mktemp("train_world"), scenes=2, duration=2.0,
                      width=160, height=90, split_val=0.5)


@pytest.fixture(scope="module")
def config_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # a 1 s trajectory horizon: the 2 s scenes then hold GT endpoints for the k-means
    cfg = TrainConfig(model=tiny_config(traj_step_s=0.25), recipe=tiny_recipe(), clip_len=2,
                      steps=2, checkpoint_every=1, warmup_steps=1, seed=5, threads=2)
    path = tmp_path_factory.mktemp("cfg") / "tiny.json"
    cfg.save(path)
    return path


def lasp_cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lasp.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def log_lines(out: Path) -> list[dict]:
    return [json.loads(ln) for ln in (out / "train_log.jsonl").read_text().splitlines()]


# -- clip sampling


def _rounded_lognormal_pmf(median_ms: float, sigma: float, ks: np.ndarray) -> np.ndarray:
    """P(round(L / frame) = k) for L lognormal(median, sigma)."""
    def cdf(x: float) -> float:
        return 0.5 * (1 + math.erf(math.log(x / median_ms) / (sigma * math.sqrt(2))))

    return np.array([cdf((k + 0.5) * FRAME_MS) - cdf(max(k - 0.5, 1e-9) * FRAME_MS)
                     for k in ks])


def _profile_gap_pmf(prof, top: int) -> np.ndarray:
    """P(gap = k) for k = 1..top, by hand from what the profile file declares: a lognormal
    latency (median, sigma) clipped to [min_ms, max_ms], rounded to whole sweeps, clipped
    to [1, top] sweeps."""
    def below(x: float) -> float:  # P(clipped latency < x)
        if x <= prof.min_ms:
            return 0.0
        if x > prof.max_ms:
            return 1.0
        return 0.5 * (1 + math.erf(math.log(x / prof.median_ms) / (prof.sigma * math.sqrt(2))))

    at_most = [below((k + 0.5) * FRAME_MS) for k in range(1, top)] + [1.0]
    return np.diff(np.r_[0.0, at_most])


def test_gaps_follow_the_configured_latency_distribution() -> None:
    iv = IntervalConfig(latency_ms=250.0, sigma=0.25, max_gap=20)
    gaps = iv.draw_gaps(np.random.default_rng(0), 40_000, FRAME_MS)
    ks = np.arange(1, 8)
    freq = np.array([(gaps == k).mean() for k in ks])
    assert np.allclose(freq, _rounded_lognormal_pmf(250.0, 0.25, ks), atol=0.01)
    fixed = IntervalConfig(latency_ms=250.0, sigma=0.0).draw_gaps(np.random.default_rng(1), 50,
                                                                  FRAME_MS)
    assert set(fixed.tolist()) == {3}
    clipped = IntervalConfig(latency_ms=2000.0, sigma=0.5, max_gap=4).draw_gaps(
        np.random.default_rng(2), 1000, FRAME_MS)
    assert clipped.min() >= 1 and clipped.max() == 4


def test_profile_intervals_are_drawn_from_the_profile() -> None:
    from lasp.shared.profiles import load_profile

    prof = load_profile("orin")
    gaps = IntervalConfig(profile="orin", max_gap=10).draw_gaps(np.random.default_rng(0), 5000,
                                                                FRAME_MS)
    freq = np.array([(gaps == k).mean() for k in range(1, 11)])
    assert np.allclose(freq, _profile_gap_pmf(prof, 10), atol=0.02)  # 5000 draws: ~3 sd


def test_profile_intervals_without_max_gap_reach_the_profiles_slowest_frame() -> None:
    """Orin at the paper's 556 ms: k = latency / frame period (~6.7 sweeps), and the
    profile's max (1111 ms, 13 sweeps) is a possible gap, not clipped at 4 or 6."""
    from lasp.shared.profiles import load_profile

    prof = load_profile("orin")
    iv = IntervalConfig(profile="orin", max_gap=None)
    assert iv.longest_gap(FRAME_MS) == round(prof.max_ms / FRAME_MS) == 13
    gaps = iv.draw_gaps(np.random.default_rng(0), 20_000, FRAME_MS)
    assert np.median(gaps) == round(prof.median_ms / FRAME_MS)
    assert gaps.max() > 6  # what the old max_gap cut off
    freq = np.array([(gaps == k).mean() for k in range(1, 14)])
    assert np.allclose(freq, _profile_gap_pmf(prof, 13), atol=0.01)  # 20 000 draws: ~3 sd
    no_profile = IntervalConfig(latency_ms=250.0, sigma=0.2, max_gap=None)
    assert no_profile.longest_gap(FRAME_MS) == round(250.0 * math.exp(0.6) / FRAME_MS)
    with pytest.raises(ValueError, match="min_gap <= max_gap"):
        IntervalConfig(min_gap=3, max_gap=2)


def test_clips_stay_in_one_scene_follow_the_gaps_and_are_deterministic(root: Path) -> None:
    ds = Dataset(root)  # both scenes
    assert len(ds.scenes) == 2
    sampler = ClipSampler(ds, 3, IntervalConfig(latency_ms=180.0, sigma=0.3))
    assert sampler.frame_ms == pytest.approx(FRAME_MS, rel=1e-3)
    clips = [sampler.sample(step_rng(7, s)) for s in range(300)]
    for c in clips:
        assert len({f.scene_token for f in c.frames}) == 1
        assert np.all(c.gaps >= 1)
        assert c.labels == c.frames
    assert {c.frames[0].scene_token for c in clips} == {s.token for s in ds.scenes}
    gaps = np.concatenate([c.gaps for c in clips])
    ks = np.arange(1, 5)
    expected = _rounded_lognormal_pmf(180.0, 0.3, ks)
    expected[0] += _rounded_lognormal_pmf(180.0, 0.3, np.array([0]))[0]  # min_gap 1
    assert np.allclose([(gaps == k).mean() for k in ks], expected, atol=0.05)
    again = [sampler.sample(step_rng(7, s)) for s in range(300)]
    assert [[f.timestamp for f in c.frames] for c in again] == \
        [[f.timestamp for f in c.frames] for c in clips]
    other = [sampler.sample(step_rng(8, s)) for s in range(300)]
    assert [[f.timestamp for f in c.frames] for c in other] != \
        [[f.timestamp for f in c.frames] for c in clips]


def test_gaps_too_long_for_a_scene_are_shortened_not_spilled(root: Path) -> None:
    ds = Dataset(root)
    n = max(len(s.frames) for s in ds.scenes)
    sampler = ClipSampler(ds, 4, IntervalConfig(latency_ms=3000.0, sigma=0.0, max_gap=40))
    for s in range(50):
        c = sampler.sample(step_rng(0, s))
        assert len({f.scene_token for f in c.frames}) == 1
        assert c.frames[-1].index < n and np.all(c.gaps >= 1)
    with pytest.raises(ValueError, match="a clip needs"):
        ClipSampler(ds, n + 1, IntervalConfig())


def test_forecast_clips_supervise_with_later_frames(root: Path) -> None:
    ds = Dataset(root, split="train")
    own = ClipSampler(ds, 3, IntervalConfig(), forecast=True)
    c = own.sample(step_rng(0, 0))
    assert len(c.frames) == len(c.labels) == 3
    assert [f.index for f in c.labels[:-1]] == [f.index for f in c.frames[1:]]
    assert c.labels[-1].index > c.frames[-1].index
    tau = ClipSampler(ds, 2, IntervalConfig(), forecast=True, forecast_tau_s=0.25)
    for s in range(20):
        c = tau.sample(step_rng(1, s))
        last = ds.scenes[0].frames[-1].index
        for f, lab in zip(c.frames, c.labels, strict=True):
            assert lab.index == min(f.index + 3, last)


# -- config


def test_train_config_json_yaml_round_trip_and_errors(tmp_path: Path) -> None:
    cfg = TrainConfig(model=tiny_config(temporal="mln"), clip_len=4, steps=7,
                      intervals=IntervalConfig(profile="orin"), lr=1e-3)
    assert TrainConfig.from_json(cfg.to_json()).to_dict() == cfg.to_dict()
    tiny_config(temporal="mln").save(tmp_path / "model.json")
    (tmp_path / "run.yaml").write_text(
        "model: model.json\nclip_len: 4\nsteps: 7\nlr: 0.001\nintervals: {profile: orin}\n"
    )
    assert TrainConfig.load(tmp_path / "run.yaml").to_dict() == cfg.to_dict()
    (tmp_path / "bad.json").write_text(json.dumps({"stepz": 3}))
    with pytest.raises(TrainConfigError, match="stepz"):
        TrainConfig.load(tmp_path / "bad.json")
    (tmp_path / "bad2.json").write_text(json.dumps({"model": {"embed_dimz": 3}}))
    with pytest.raises(TrainConfigError, match="embed_dimz"):
        TrainConfig.load(tmp_path / "bad2.json")
    with pytest.raises(TrainConfigError, match="steps"):
        TrainConfig(steps=0)
    with pytest.raises(TrainConfigError, match="class_weights"):
        TrainConfig(recipe=RecipeConfig(class_weights=(1.0, 2.0)))  # one per class
    (tmp_path / "bad3.json").write_text(json.dumps({"recipe": {"loss_clz": 3}}))
    with pytest.raises(TrainConfigError, match="loss_clz"):
        TrainConfig.load(tmp_path / "bad3.json")


def test_a_config_of_before_the_split_moves_the_recipe_keys_out_of_the_model(tmp_path: Path
                                                                            ) -> None:
    """The recipe's keys inside `model` (inline or in a ModelConfig file) join `recipe`:
    the run is the one the split form describes."""
    recipe = tiny_recipe(loss_traj=0.5, traj_train_topk=100, forecast=True)
    cfg = TrainConfig(model=tiny_config(temporal="mln"), recipe=recipe, steps=7)
    new = cfg.to_dict()
    assert set(new["recipe"]) == set(recipe.to_dict()) and "loss_traj" not in new["model"]
    old = {k: v for k, v in new.items() if k != "recipe"}
    old["model"] = new["model"] | new["recipe"]
    assert TrainConfig.from_dict(json.loads(json.dumps(old))) == cfg
    assert TrainConfig.from_json(cfg.to_json()) == cfg
    (tmp_path / "model.json").write_text(json.dumps(old["model"]))
    from_file = TrainConfig.load(_write(tmp_path / "run.json", old | {"model": "model.json"}))
    assert from_file == cfg
    # a key in both places is refused, whatever the values
    both = old | {"recipe": {"loss_traj": 0.5}}
    with pytest.raises(TrainConfigError, match="loss_traj"):
        TrainConfig.from_dict(both)


def _write(path: Path, doc: dict) -> Path:
    path.write_text(json.dumps(doc))
    return path


DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "train"
DEPLOY_CONFIGS = sorted(DEPLOY.glob("*.json"))
# every deploy/train config as TrainConfig.load resolves it (to_json), recorded from the
# full flat files before they were rewritten to extend their predecessors
RECORDED = Path(__file__).resolve().parent / "data" / "train_configs.json"


def record_deploy_configs() -> None:
    """Record the resolved deploy/train configs again, after a change made on purpose:
    `.venv/bin/python tests/test_training.py`."""
    docs = {p.name: json.loads(TrainConfig.load(p).to_json()) for p in DEPLOY_CONFIGS}
    lines = [f" {json.dumps(k)}: {json.dumps(v, sort_keys=True)}" for k, v in docs.items()]
    RECORDED.write_text("{\n" + ",\n".join(lines) + "\n}\n")


def test_the_recorded_deploy_configs_are_those_of_deploy_train() -> None:
    assert sorted(json.loads(RECORDED.read_text())) == [p.name for p in DEPLOY_CONFIGS]


@pytest.mark.parametrize("path", DEPLOY_CONFIGS, ids=[p.name for p in DEPLOY_CONFIGS])
def test_every_deploy_training_config_resolves_to_its_recorded_run(path: Path, capsys) -> None:
    """Each config, its `extends` chain resolved, is the run recorded for it: rewriting a
    stage to list only what differs from the one before changed no value. Each is written
    in the split form (no recipe key inside `model`), and every key it writes wins."""
    cfg = TrainConfig.load(path)
    assert json.loads(cfg.to_json()) == json.loads(RECORDED.read_text())[path.name]
    doc = json.loads(path.read_text())
    assert not set(doc.get("model", {})) & RECIPE_FIELDS
    resolved = json.loads(cfg.to_json())
    for key, value in doc.items():
        if key in ("model", "recipe", "intervals"):
            assert {k: resolved[key][k] for k in value} == value, key
        elif key != "extends":
            assert resolved[key] == value, key
    assert TrainConfig.from_json(cfg.to_json()) == cfg  # the resolved form reads back
    out = capsys.readouterr()
    assert not out.out and not out.err  # silently


def test_extends_lays_a_config_over_its_parent(tmp_path: Path) -> None:
    """A child lists what differs: `model`, `recipe` and `intervals` merge key by key (the
    flat parent's recipe keys may be overridden in either place), other keys replace;
    the parent is found relative to the child's folder, JSON under YAML alike."""
    base = {"steps": 7, "clip_len": 4, "seed": 3,
            "model": tiny_config(temporal="mln", extra={"a": 1, "b": 2}).to_dict()
            | {"loss_traj": 0.5, "dn_groups": 2},  # flat: recipe keys among the model's
            "intervals": {"latency_ms": 250.0, "sigma": 0.1}}
    _write(tmp_path / "base.json", base)
    (tmp_path / "sub").mkdir()
    _write(tmp_path / "sub" / "child.json",
           {"extends": "../base.json", "steps": 9,
            "model": {"temporal": "ode", "extra": {"b": 3}, "dn_groups": 1},
            "recipe": {"loss_traj": 0.7}, "intervals": {"sigma": 0.2}})
    (tmp_path / "sub" / "grandchild.yaml").write_text(
        "extends: child.json\nseed: 4\nrecipe: {forecast: true}\n")
    expected = TrainConfig(model=tiny_config(temporal="ode", extra={"a": 1, "b": 3}),
                           recipe=RecipeConfig(loss_traj=0.7, dn_groups=1),
                           steps=9, clip_len=4, seed=3,
                           intervals=IntervalConfig(latency_ms=250.0, sigma=0.2))
    assert TrainConfig.load(tmp_path / "sub" / "child.json") == expected
    assert TrainConfig.load(tmp_path / "sub" / "grandchild.yaml") == replace(
        expected, seed=4, recipe=replace(expected.recipe, forecast=True))
    assert TrainConfig.load(tmp_path / "base.json").steps == 7  # the parent is untouched
    assert "extends" not in json.loads(expected.to_json())  # a run records the resolved form


@pytest.mark.parametrize(("files", "match"), [
    ({"a.json": {"extends": "b.json"}, "b.json": {"extends": "a.json"}},
     r"b.json: extends a.json: a cycle \(a.json -> b.json -> a.json\)"),
    ({"a.json": {"extends": "a.json"}}, r"extends a.json: a cycle \(a.json -> a.json\)"),
    ({"a.json": {"extends": "b.json"}, "b.json": {"extends": "c.json", "steps": 2},
      "c.json": {"extends": "b.json"}}, r"c.json: extends b.json: a cycle"),
    ({"a.json": {"extends": "missing.json", "steps": 2}}, r"extends missing.json: no such file"),
    ({"a.json": {"extends": 3}}, "extends must be a file name"),
    ({"a.json": {"extends": "b.json"}, "b.json": {"stepz": 2}}, "stepz"),
    ({"a.json": {"extends": "b.json", "model": {"loss_traj": 1.0},
                 "recipe": {"loss_traj": 2.0}}, "b.json": {}}, "both"),
])
def test_an_extends_cycle_or_a_missing_parent_is_a_clear_error(tmp_path: Path, files: dict,
                                                               match: str) -> None:
    for name, doc in files.items():
        _write(tmp_path / name, doc)
    with pytest.raises(TrainConfigError, match=match):
        TrainConfig.load(tmp_path / "a.json")


def test_extends_needs_a_file() -> None:
    with pytest.raises(TrainConfigError, match=r"TrainConfig\.load"):
        TrainConfig.from_dict({"extends": "lasp_small.json", "steps": 3})


def test_class_balance_weights_rare_classes_up_and_keeps_the_mean_box_weight(root: Path
                                                                            ) -> None:
    from lasp.shared.training.class_balance import (
        class_annotation_counts,
        class_balanced_weights,
    )
    from lasp.shared.training.loop import with_class_balance

    counts = np.array([400, 100, 25, 0])
    w = np.array(class_balanced_weights(counts, 0.5))
    assert w[0] < w[1] < w[2] == w[3]  # the absent class gets the largest weight
    assert (counts * w).sum() == pytest.approx(counts.sum(), rel=1e-3)
    assert np.allclose(class_balanced_weights(counts, 0.0)[:3], 1.0, atol=1e-3)
    ds = Dataset(root, split="train")
    per_class = class_annotation_counts(ds, 10)
    every = class_annotation_counts(Dataset(root), 10)
    assert 0 < per_class.sum() < every.sum()  # counted over the chosen split only
    cfg = TrainConfig(model=tiny_config(), class_balance=0.5)
    recipe = with_class_balance(cfg, ds)
    assert recipe.class_weights == class_balanced_weights(per_class, 0.5)
    assert with_class_balance(replace(cfg, recipe=recipe), ds) == recipe  # resume: same
    wrong = replace(cfg, recipe=replace(recipe, class_weights=(1.0,) * 10))
    with pytest.raises(TrainConfigError, match="class_weights"):
        with_class_balance(wrong, ds)
    with pytest.raises(TrainConfigError, match="class_balance"):
        TrainConfig(class_balance=2.0)


def test_lr_warms_up_then_decays_by_cosine() -> None:
    f = [lr_factor(s, 10, 110, 0.01) for s in range(110)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert f[10] == pytest.approx(1.0)
    assert f[60] == pytest.approx(0.01 + 0.99 * 0.5)
    assert np.all(np.diff(f[10:]) <= 0)
    assert lr_factor(110, 10, 110, 0.01) == pytest.approx(0.01)


# -- commands


def test_cli_errors_are_one_line_with_exit_2(root: Path, tmp_path: Path) -> None:
    (tmp_path / "bad.json").write_text(json.dumps({"lr": 1e-3, "bogus": 1}))
    r = lasp_cli("train", "--data", str(root), "--config", str(tmp_path / "bad.json"),
                 "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "bogus" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = lasp_cli("train", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "nowhere" in r.stderr
    r = lasp_cli("train", "--data", str(root), "--out", str(tmp_path / "o2"), "--resume")
    assert r.returncode == 2 and "checkpoint" in r.stderr
    r = lasp_cli("eval", "--data", str(root), "--checkpoint", str(tmp_path / "none.pt"))
    assert r.returncode == 2 and "none.pt" in r.stderr


@pytest.fixture(scope="module")
def trained(root: Path, config_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    r = lasp_cli("train", "--data", str(root), "--config", str(config_file), "--out", str(out),
                 "--no-progress")
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.slow
def test_two_step_training_writes_checkpoint_and_log(root: Path, trained: Path) -> None:
    from lasp.shared.model import compute_intention_points, load_checkpoint
    from lasp.shared.model.intention import default_intention_points

    lines = log_lines(trained)
    assert [ln["step"] for ln in lines] == [1, 2]
    for ln in lines:
        for k in ("loss", "cls", "box", "dn_box", "traj", "mode", "dense"):
            assert math.isfinite(ln[k]), k
        assert not ln["skipped"] and math.isfinite(ln["grad_norm"])
    assert lines[0]["lr"] == pytest.approx(4e-4)
    model, extra = load_checkpoint(trained / "checkpoint_last.pt")
    assert extra["step"] == 2 and "optimizer" in extra and "torch_rng" in extra
    assert TrainConfig.from_json(extra["train_config"]).steps == 2
    assert model.intention_points.shape == (model.cfg.num_classes, model.cfg.num_modes, 2)
    fallback = default_intention_points(model.cfg.num_classes, model.cfg.num_modes,
                                        model.cfg.traj_horizon_s)
    assert not np.allclose(model.intention_points, fallback)  # k-means over the data...
    points = compute_intention_points(Dataset(root, split="train"), model.cfg.num_modes,
                                      model.cfg.traj_horizon_s, seed=5)
    assert np.allclose(model.intention_points, points)  # ...of the training split
    _, slim = load_checkpoint(trained / "model.pt")
    assert slim["step"] == 2 and "optimizer" not in slim


@pytest.mark.slow
def test_resume_continues_from_the_saved_step_like_an_uninterrupted_run(
    root: Path, config_file: Path, trained: Path, tmp_path: Path
) -> None:
    import shutil

    from lasp.shared.training.loop import train

    resumed = tmp_path / "resumed"
    shutil.copytree(trained, resumed)
    r = lasp_cli("train", "--data", str(root), "--out", str(resumed), "--resume", "--steps", "3",
                 "--no-progress")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["started_at"] == 2 and summary["steps"] == 3
    lines = log_lines(resumed)
    assert [ln["step"] for ln in lines] == [1, 2, 3]
    straight = replace(TrainConfig.load(config_file), steps=3)
    train(straight, root, tmp_path / "straight", progress=False)
    ref = log_lines(tmp_path / "straight")
    assert ref[1]["loss"] == pytest.approx(lines[1]["loss"], rel=1e-5)
    assert ref[2]["gaps"] == lines[2]["gaps"]
    assert ref[2]["loss"] == pytest.approx(lines[2]["loss"], rel=1e-4)
    assert ref[2]["lr"] == pytest.approx(lines[2]["lr"])


def _to_flat_form(run: Path) -> None:
    """Rewrite a run folder as a run of before the recipe split: flat model configs (the
    recipe's keys inside `model`) in its checkpoints and train_config.json."""
    import torch

    def flat(train_config: str) -> str:
        doc = json.loads(train_config)
        doc["model"] = doc["model"] | doc.pop("recipe")
        return json.dumps(doc, indent=1, sort_keys=True)

    for name in ("checkpoint_last.pt", "model.pt"):
        raw = torch.load(run / name, weights_only=True)
        raw["config"] = json.dumps(json.loads(raw["config"]) | json.loads(raw.pop("recipe")))
        raw["extra"]["train_config"] = flat(raw["extra"]["train_config"])
        torch.save(raw, run / name)
    (run / "train_config.json").write_text(flat((run / "train_config.json").read_text()))


@pytest.mark.slow
def test_resume_of_a_run_of_before_the_split_continues_it(root: Path, trained: Path,
                                                          tmp_path: Path) -> None:
    """`lasp train --resume` of an old run, bare (the checkpoint's own training config) and
    with the run's old train_config.json, trains on exactly as the split form does."""
    import shutil

    lines, stderr = {}, {}
    for name, old, config in (("new", False, False), ("old", True, False),
                              ("old_config", True, True)):
        run = tmp_path / name
        shutil.copytree(trained, run)
        if old:
            _to_flat_form(run)
            assert "recipe" not in json.loads((run / "train_config.json").read_text())
        args = ["--config", str(run / "train_config.json")] if config else []
        r = lasp_cli("train", "--data", str(root), "--out", str(run), "--resume", "--steps", "3",
                     "--no-progress", *args)
        assert r.returncode == 0, r.stderr
        stderr[name] = r.stderr
        lines[name] = log_lines(run)
        assert [ln["step"] for ln in lines[name]] == [1, 2, 3]
    for name in ("old", "old_config"):
        assert stderr[name] == stderr["new"]  # no warnings about the old form
        assert lines[name][2]["loss"] == lines["new"][2]["loss"]
        assert lines[name][2]["gaps"] == lines["new"][2]["gaps"]


@pytest.mark.slow
def test_resume_may_switch_decoding_only_fields_but_not_the_network(
    root: Path, config_file: Path, trained: Path, tmp_path: Path
) -> None:
    import shutil

    from lasp.shared.model import load_checkpoint

    base = TrainConfig.load(config_file)
    for name, changed, refused in (
        ("gate", replace(base, model=replace(base.model, motion_gate=True)), None),
        ("wider", replace(base, model=replace(base.model, ffn_dims=base.model.ffn_dims * 2)),
         "ffn_dims"),
        ("recipe", replace(base, recipe=replace(base.recipe, loss_cls=1.0)), "loss_cls"),
    ):
        run = tmp_path / name
        shutil.copytree(trained, run)
        replace(changed, steps=3).save(tmp_path / f"{name}.json")
        r = lasp_cli("train", "--data", str(root), "--out", str(run), "--resume",
                     "--config", str(tmp_path / f"{name}.json"), "--no-progress")
        if refused is None:
            assert r.returncode == 0, r.stderr
            shipped, extra = load_checkpoint(run / "model.pt")
            assert shipped.cfg.motion_gate and extra["step"] == 3
        else:
            assert r.returncode == 2
            assert f"differs from the training config in {refused}" in r.stderr


@pytest.mark.slow
def test_init_starts_a_new_stage_from_a_run_and_until_stops_on_its_schedule(
    root: Path, config_file: Path, trained: Path, tmp_path: Path
) -> None:
    """Staged training: weights (and intention points) carried over, new modules fresh."""
    import torch

    from lasp.shared.model import load_checkpoint, read_checkpoint

    base = TrainConfig.load(config_file)
    stage = replace(base, steps=4, model=replace(base.model, num_proposals=4), frozen_bn=True,
                    class_balance=0.5)
    stage.save(tmp_path / "stage2.json")
    out = tmp_path / "stage2"
    r = lasp_cli("train", "--data", str(root), "--config", str(tmp_path / "stage2.json"),
                 "--out", str(out), "--init", str(trained / "model.pt"), "--reinit", "temporal",
                 "--until", "2", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "fresh" in r.stderr and "proposals.content" in r.stderr and "temporal" in r.stderr
    summary = json.loads(r.stdout)
    assert summary["steps"] == 2
    lines = log_lines(out)
    assert [ln["step"] for ln in lines] == [1, 2]
    assert lines[1]["lr"] == pytest.approx(4e-4 * lr_factor(1, 1, 4, 0.01))  # 4-step cosine
    source, _ = load_checkpoint(trained / "model.pt")
    model, extra = load_checkpoint(out / "checkpoint_last.pt")
    assert extra["step"] == 2
    assert np.array_equal(model.intention_points, source.intention_points)
    # frozen batch norm: the stage kept the statistics it started from
    stats = [k for k in model.state_dict() if k.startswith("backbone") and "running_" in k]
    assert stats and all(torch.equal(model.state_dict()[k], source.state_dict()[k])
                         for k in stats)
    recipe = RecipeConfig.from_dict(read_checkpoint(out / "checkpoint_last.pt").recipe)
    assert len(recipe.class_weights) == model.cfg.num_classes  # class balance recorded
    # the model.pt of a run is float16 on disk; a weight the stage barely moved stays close
    raw = torch.load(out / "model.pt", weights_only=True)["state_dict"]
    assert raw["backbone.neck.weight"].dtype == torch.float16
    # errors: one line, exit 2
    r = lasp_cli("train", "--data", str(root), "--config", str(config_file), "--out",
                 str(tmp_path / "x"), "--init", str(tmp_path / "missing.pt"))
    assert r.returncode == 2 and "missing.pt" in r.stderr
    r = lasp_cli("train", "--data", str(root), "--config", str(config_file), "--out",
                 str(tmp_path / "y"), "--init", str(trained / "model.pt"), "--reinit", "nosuch")
    assert r.returncode == 2 and "nosuch" in r.stderr
    r = lasp_cli("train", "--data", str(root), "--out", str(out), "--resume", "--until", "1")
    assert r.returncode == 2 and "nothing to do" in r.stderr


@pytest.mark.slow
def test_eval_reports_detection_and_trajectory_metrics(root: Path, trained: Path,
                                                       tmp_path: Path) -> None:
    r = lasp_cli("eval", "--data", str(root), "--checkpoint", str(trained / "model.pt"),
                 "--split", "val", "--interval-ms", "83", "orin", "--json",
                 str(tmp_path / "m.json"))
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report == json.loads((tmp_path / "m.json").read_text())
    assert report["step"] == 2 and len(report["scenes"]) == 1
    regular, irregular = report["intervals"]["fixed:83ms"], report["intervals"]["profile:orin"]
    n = len(Dataset(root, split="val").frames)
    assert regular["frames"] == n and 0 < irregular["frames"] < n
    assert irregular["interval_ms"]["mean"] > 1.5 * regular["interval_ms"]["mean"]
    for e in (regular, irregular):
        for k in ("mAP", "NDS", "mATE", "minADE", "minFDE"):
            assert k in e
        assert 0.0 <= e["mAP"] <= 1.0 and e["samples"] == e["frames"]
    # minADE / minFDE for value: every frame's predictions scored again, by hand
    from helpers.trajectories import min_ade_fde_by_hand

    from lasp.shared.model import load_checkpoint
    from lasp.shared.scoring.ground_truth import GroundTruthCache
    from lasp.shared.training.evaluate import predict_scene

    model, _ = load_checkpoint(str(trained / "model.pt"))
    model.eval()
    val, times = Dataset(root, split="val"), np.asarray(model.cfg.traj_times, np.float64)
    cache, pairs = GroundTruthCache(val), []
    for scene in val.scenes:
        for f, pred in zip(scene.frames, predict_scene(model, scene.frames, 0.0), strict=True):
            pairs.append((cache.with_future(f.scene_token, f.timestamp, times), pred))
    ade, fde, n = min_ade_fde_by_hand(*zip(*[(g, p) for g, p in pairs if g is not None],
                                           strict=True))
    assert regular["trajectory"]["count"] == n > 0
    assert regular["minADE"] == pytest.approx(ade, rel=1e-4)
    assert regular["minFDE"] == pytest.approx(fde, rel=1e-4)


@pytest.mark.slow
def test_eval_without_memory_is_every_frame_alone(root: Path, trained: Path,
                                                  tmp_path: Path) -> None:
    from lasp.shared.model import load_checkpoint
    from lasp.shared.training.evaluate import predict_scene

    model, _ = load_checkpoint(str(trained / "model.pt"))
    model.eval()
    frames = Dataset(root).scenes[0].frames[:4:2]
    alone = [predict_scene(model, [f], 0.0)[0] for f in frames]
    streamed = predict_scene(model, frames, 0.0)
    no_memory = predict_scene(model, frames, 0.0, carry_memory=False)
    for got, want in zip(no_memory, alone, strict=True):
        assert np.allclose(got.center, want.center, atol=1e-5)
    assert not np.allclose(streamed[-1].center, alone[-1].center, atol=1e-4)  # memory counts
    r = lasp_cli("eval", "--data", str(root), "--checkpoint", str(trained / "model.pt"),
                 "--split", "val", "--interval-ms", "orin", "--no-memory", "--table")
    assert r.returncode == 0, r.stderr
    assert "every frame alone" in r.stdout and "profile:orin" in r.stdout


@pytest.mark.slow
def test_eval_ablate_and_diagnose_report_what_they_did(root: Path, trained: Path,
                                                       tmp_path: Path) -> None:
    out = tmp_path / "diag.json"
    r = lasp_cli("eval", "--data", str(root), "--checkpoint", str(trained / "model.pt"),
                 "--split", "val", "--interval-ms", "250", "--ablate", "propagated",
                 "--diagnose", "--diagnose-score", "0", "--table", "--json", str(out))
    assert r.returncode == 0, r.stderr
    assert "masked out of every frame: propagated" in r.stdout
    assert "query groups" in r.stdout and "propagated anchors" in r.stdout
    report = json.loads(out.read_text())
    assert report["ablate"] == ["propagated"]
    groups = report["diagnostics"]["fixed:250ms"]["groups"]
    assert groups["propagated"]["boxes"] == 0 and groups["new"]["boxes"] > 0
    bad = lasp_cli("eval", "--data", str(root), "--checkpoint", str(trained / "model.pt"),
                   "--no-memory", "--ablate", "temporal-keys")
    assert bad.returncode == 2 and "--no-memory" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


# -- plugin


def _frame_input(frame):
    from lasp.shared.detectors.base import CameraInput, FrameInput

    cams = tuple(CameraInput(c.channel, c.jpeg_bytes(), c.intrinsic, c.sensor_to_ego,
                             c.ego_to_global) for c in frame.cameras)
    return FrameInput(frame.scene_name, frame.index, frame.timestamp, frame.sample_token, cams)


def _memory_entries(det) -> int:
    """Valid entries in the plugin's memory queue (0 after a reset)."""
    return 0 if det.memory is None else int(det.memory.valid.sum())


@pytest.mark.slow
def test_lasp_plugin_streams_global_boxes_with_memory_and_resets(root: Path,
                                                                 trained: Path) -> None:
    from lasp.shared.detectors.registry import make_detector
    from lasp.shared.model import decode_boxes, load_checkpoint, make_batch

    ckpt = str(trained / "model.pt")
    det = make_detector("lasp", checkpoint=ckpt, threads=1, score_threshold=0.0)
    assert det.name == "lasp" and det.threads == 1
    ds = Dataset(root)
    a, b = ds.scenes[0].frames, ds.scenes[1].frames
    seq = [a[0], a[2], a[5]]
    outs = [det.detect(_frame_input(f)) for f in seq]
    assert _memory_entries(det) > 0
    model, _ = load_checkpoint(ckpt)
    cfg = model.cfg

    def ref(frames):
        memory, res = None, None
        for f in frames:
            res, memory = model.step(make_batch([f], cfg), memory)
        return decode_boxes(res, cfg.traj_times, score_threshold=0.0)

    with_memory, without = ref(seq), ref(seq[-1:])
    assert np.allclose(outs[-1].center, with_memory.center, atol=1e-4)
    assert not np.allclose(outs[-1].center, without.center, atol=1e-4)
    for boxes, f in zip(outs, seq, strict=True):
        assert len(boxes) > 0
        assert boxes.traj.shape == (len(boxes), cfg.num_modes, cfg.traj_steps, 2)
        assert np.allclose(boxes.traj_times, cfg.traj_times)
        inv = invert_pose(f.ego_to_global)
        ego_xyz = boxes.center @ inv[:3, :3].T + inv[:3, 3]  # global -> this frame's ego
        assert np.all(np.abs(ego_xyz[:, :2]) <= 51.2 + 1e-3)
    det.reset()
    assert _memory_entries(det) == 0
    first_b = det.detect(_frame_input(b[0]))
    assert np.allclose(first_b.center, ref([b[0]]).center, atol=1e-4)
    # a frame of another scene without a reset() clears the memory too
    det.detect(_frame_input(b[3]))
    again = det.detect(_frame_input(a[0]))
    assert np.allclose(again.center, outs[0].center, atol=1e-4)


def test_a_forecasting_target_is_the_box_at_t_plus_tau(root: Path) -> None:
    """The forecasting baseline (StreamYOLO-style, Table IV): frame t is supervised with the
    ground truth of the sweep nearest t + tau, expressed in frame t's ego frame."""
    from lasp.shared.model.inputs import frame_targets

    ds = Dataset(root)
    tau_s = 0.556
    sampler = ClipSampler(ds, 2, IntervalConfig(latency_ms=250.0, sigma=0.0), forecast=True,
                          forecast_tau_s=tau_s)
    cfg = tiny_config()
    clip = sampler.sample(step_rng(3, 0))
    for frame, label in zip(clip.frames, clip.labels, strict=True):
        assert label.scene_token == frame.scene_token
        assert abs(label.timestamp - frame.timestamp - tau_s * 1e6) <= FRAME_MS * 1e3 / 2 + 1
        target = frame_targets(ds, frame, cfg, label_frame=label)
        gt_later = ds.ground_truth(label).boxes
        # back to the global frame: the targets are the later boxes, not frame t's
        pose = frame.ego_to_global
        centre = target.center.numpy().astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
        d = np.linalg.norm(centre[:, None, :2] - gt_later.center[None, :, :2], axis=-1)
        assert len(centre) and d.min(axis=1).max() < 1e-3
        now = ds.ground_truth(frame).boxes
        moved = np.linalg.norm(centre[:, None, :2] - now.center[None, :, :2], axis=-1).min(1)
        assert moved.max() > 0.5  # something moved over tau: the target is not frame t's box


if __name__ == "__main__":
    record_deploy_configs()
