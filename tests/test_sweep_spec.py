from pathlib import Path

import pytest

from mjpbench.errors import InputError
from mjpbench.sweep.spec import load_spec, parse_spec, ratio_range

def test_with_methods_keeps_the_specs_order_and_run_ids_and_drops_emptied_grids() -> None:
    spec = parse_spec({"name": "x", "methods": ["anchor_ft", "random", "mjp"],
                       "grid": [{"seeds": [0]}, {"seeds": [1], "methods": ["anchor_ft"]}]}, "x.toml")
    sub = spec.with_methods(("mjp", "random"))
    assert [(r.method, r.seed) for r in sub.runs()] == [("random", 0), ("mjp", 0)]
    whole = {r.run_id for r in spec.runs()}
    assert {r.run_id for r in sub.runs()} <= whole
    with pytest.raises(InputError, match=r"--methods: 'mjp_std' is not in sweep 'x' \(it runs anchor_ft, mjp, random\)"):
        spec.with_methods(("mjp_std",))


@pytest.mark.parametrize("methods, message", [
    ("nope", "--methods: 'nope' is not in sweep"), ("anchor_ft,,mjp", "--methods: expected comma-separated names"),
    ("mjp,mjp", "--methods: has duplicates"),
])
def test_run_with_bad_methods_exits_2_naming_the_option(tmp_path: Path, methods: str, message: str) -> None:
    from typer.testing import CliRunner

    from mjpbench.cli import app

    args = ["run", "sweeps/ci.toml", f"--methods={methods}", "--store", str(tmp_path / "s"), "--work", str(tmp_path / "w")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "s").exists()


SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"


def test_ratio_range_is_inclusive_and_drift_free():
    assert ratio_range(0.0, 0.6, 0.1) == (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    assert ratio_range(0.5, 0.5, 0.1) == (0.5,)
    with pytest.raises(InputError, match="above"):
        ratio_range(0.6, 0.0, 0.1)
    with pytest.raises(InputError, match="step"):
        ratio_range(0.0, 0.6, 0.0)


def test_grid_order_and_unique_run_ids():
    spec = parse_spec({"name": "t", "preset": "tiny", "tasks": ["det", "seg"], "ratios": [0.0, 0.5], "views": [1, 2]}, "t.toml")
    ids = [k.run_id for k in spec.runs()]
    assert len(ids) == 8 == len(set(ids))
    assert ids[0].startswith("det-tiny-mjp-r0.00-v1-s0-")
    assert ids[-1].startswith("seg-tiny-mjp-r0.50-v2-s0-")


def test_sub_grids_are_unioned_without_duplicates():
    doc = {"name": "p", "preset": "tiny", "grid": [{"ratio": {"from": 0.0, "to": 0.6, "step": 0.3}},
                                                    {"ratios": [0.3], "views": [1, 6]}]}
    keys = parse_spec(doc, "p.toml").runs()
    assert [(k.ratio, k.views) for k in keys] == [(0.0, 1), (0.3, 1), (0.6, 1), (0.3, 6)]


def test_budget_changes_the_variant_and_the_preset():
    a = parse_spec({"name": "a", "preset": "tiny"}, "a")
    b = parse_spec({"name": "a", "preset": "tiny", "budget": {"iters": [1, 1, 1, 1]}}, "b")
    assert a.variant != b.variant
    assert b.preset_obj().train.stage_iters == (1, 1, 1, 1)
    c = parse_spec({"name": "a", "preset": "tiny", "budget": {"finetune_lr_scale": 0.1}}, "c")
    assert c.preset_obj().train.finetune_lr_scale == 0.1 and c.variant not in (a.variant, b.variant)


@pytest.mark.parametrize(
    "doc, message",
    [
        ({"preset": "tiny"}, r"t\.toml: name: missing"),
        ({"name": "x", "colour": 1}, r"t\.toml: colour: unknown field"),
        ({"name": "x", "ratios": [1.0]}, r"t\.toml: ratios: each ratio must be in \[0, 1\)"),
        ({"name": "x", "methods": ["nope"]}, r"t\.toml: methods: unknown method 'nope'"),
        ({"name": "x", "tasks": ["det", "det"]}, r"t\.toml: tasks: has duplicates"),
        ({"name": "x", "views": [7]}, r"t\.toml: views: each view count must be an integer in 1\.\.6"),
        ({"name": "x", "preset": "huge"}, r"t\.toml: preset: unknown preset 'huge'"),
        ({"name": "x", "budget": {"iters": [1, 2]}}, r"t\.toml: budget\.iters"),
        ({"name": "x", "budget": {"epochs": 3}}, r"t\.toml: budget\.epochs: unknown field"),
        ({"name": "x", "budget": {"finetune_lr_scale": 0}}, r"t\.toml: budget\.finetune_lr_scale: must be a number"),
        ({"name": "x", "ratio": {"from": 0.5, "to": 0.1}}, r"from \(0\.5\) is above to \(0\.1\)"),
        ({"name": "x", "ratio": {"to": 0.1}}, r"t\.toml: ratio\.from: missing"),
        ({"name": "x", "grid": [{"colour": 1}]}, r"t\.toml: grid\[0\]\.colour: unknown field"),
        ({"name": "x", "grid": [{"ratios": [2.0]}]}, r"grid\[0\]: ratios"),
    ],
)
def test_bad_specs_name_file_and_field(doc, message):
    with pytest.raises(InputError, match=message):
        parse_spec(doc, "t.toml")


def test_malformed_toml_names_the_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("name = \n")
    with pytest.raises(InputError, match=r"bad\.toml: malformed TOML"):
        load_spec(path)
    with pytest.raises(InputError, match="no such sweep spec"):
        load_spec(tmp_path / "missing.toml")


@pytest.mark.parametrize("name", ["ratio", "views", "methods", "ci", "paper"])
def test_committed_specs_parse(name):
    spec = load_spec(SWEEPS / f"{name}.toml")
    assert spec.name == name
    assert spec.runs()


def test_paper_spec_is_the_papers_grid():
    spec = load_spec(SWEEPS / "paper.toml")
    keys = spec.runs()
    det = [(k.ratio, k.views) for k in keys if k.task == "det" and k.method == "mjp"]
    assert det == [(r, 1) for r in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)] + [(0.5, 2), (0.5, 4), (0.5, 6)]
    from mjpbench.methods import METHODS

    table3 = {k.method for k in keys if k.task == "det" and k.ratio == 0.5 and k.views == 1}
    # every registered method once at r = 0.5, but the design ablations (sweeps/mjp_design.toml)
    assert table3 == {n for n, m in METHODS.items() if not getattr(m, "ablation", False)}
    assert spec.preset == "paper"


@pytest.mark.parametrize("command", [["sweep", "ratio"], ["sweep", "views"], ["compare-methods"], ["run", "sweeps/ci.toml"]])
@pytest.mark.parametrize("seeds, message", [
    ("0,0", "--seeds: has duplicates"), ("-1", "--seeds: '-1' is not a non-negative integer"),
    ("1.5", "--seeds: '1.5' is not a non-negative integer"), ("a,1", "--seeds: 'a' is not"),
    ("", "--seeds: expected comma-separated"),
])
def test_bad_seeds_exit_2_naming_the_option(tmp_path: Path, command: list[str], seeds: str, message: str) -> None:
    from typer.testing import CliRunner

    from mjpbench.cli import app

    args = [*command, f"--seeds={seeds}", "--store", str(tmp_path / "s"), "--work", str(tmp_path / "w")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "s").exists()


def test_with_seeds_replaces_the_seeds_of_every_grid() -> None:
    spec = parse_spec({"name": "x", "seeds": [0], "grid": [{"ratios": [0.5]}, {"ratios": [0.3], "seeds": [4]}]}, "x.toml")
    runs = spec.with_seeds((0, 1, 2)).runs()
    assert sorted({(r.ratio, r.seed) for r in runs}) == [(0.3, 0), (0.3, 1), (0.3, 2), (0.5, 0), (0.5, 1), (0.5, 2)]


SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"


@pytest.mark.parametrize("path", sorted(SWEEPS.glob("*.toml")), ids=lambda p: p.name)
def test_every_committed_sweep_spec_loads(path):
    assert load_spec(path).runs()


def test_the_finetune_lr_grid_shares_the_core_grids_anchors_but_not_its_rows():
    from mjpbench.train.checkpoints import anchor_key

    core, low = load_spec(SWEEPS / "mjp_core.toml"), load_spec(SWEEPS / "mjp_finetune_lr.toml")
    assert low.preset_obj().train.finetune_lr_scale == 0.1 and core.preset_obj().train.finetune_lr_scale == 1.0
    assert anchor_key(low.preset_obj(), "det", 0) == anchor_key(core.preset_obj(), "det", 0)
    assert low.variant != core.variant
    assert {k.method for k in low.runs()} == {"anchor_ft", "mjp_heatmap"} and {k.seed for k in low.runs()} == {0, 1, 2}
