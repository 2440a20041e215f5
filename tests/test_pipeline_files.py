"""Pipeline files: the strict schema, per-plugin params, overrides, inheritance, CLI errors."""

import json
import re

import pytest
import yaml

from recon.core import load_pipeline
from recon.core.cli import main
from recon.core.config.jsonschema import pipeline_json_schema
from recon.core.config.loader import dump_pipeline, load_pipeline_dict
from recon.core.contracts.errors import PipelineError
from recon.core.registry import get_registry


def run_cli(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, " ".join(out.err.split())


def test_reference_pipeline_validates_with_every_paper_number(capsys):
    code, out, _ = run_cli(capsys, "validate", "enhanced_pix2vox")
    assert code == 0
    spec = yaml.safe_load(out)
    assert spec["model"]["encoder"]["params"]["arch"] == "resnet50"
    assert spec["model"]["fuser"] == {"type": "attention", "params": {"hidden": 512, "dropout": 0.5}}
    terms = {t["type"]: t["weight"] for t in spec["loss"]["params"]["terms"]}
    assert terms == {"bce": 0.3, "dice": 0.3, "focal": 0.2, "iou": 0.2}
    focal = next(t for t in spec["loss"]["params"]["terms"] if t["type"] == "focal")
    assert focal["params"] == {"alpha": 0.25, "gamma": 2.0}
    t = spec["train"]
    assert (t["lr"], t["weight_decay"], t["accumulation_steps"], t["batch_size"], t["epochs"]) == (
        5e-4,
        1e-4,
        2,
        8,
        100,
    )
    assert t["early_stopping_patience"] == 15 and t["amp"] is True and t["scheduler"] == "cosine"
    assert [p["type"] for p in spec["postproc"]] == ["gaussian", "threshold", "closing", "dilation"]
    assert spec["data"]["resolution"] == 64 and spec["data"]["image_size"] == 224


def test_misspelt_plugin_name(capsys):
    code, _, err = run_cli(capsys, "validate", "enhanced_pix2vox", "--set", "model.fuser.type=atention")
    assert code == 2
    assert "unknown fuser 'atention' at" in err and "model.fuser.type" in err
    assert "did you mean 'attention'?" in err
    assert re.search(r"available: attention, [a-z_, ]*view_attention \(recon 0\.1\.0\)", err)
    assert "Traceback" not in err


def test_bad_and_unknown_parameters(capsys):
    code, _, err = run_cli(
        capsys,
        "validate",
        "enhanced_pix2vox",
        "--set",
        "model.decoder.params.resolution=48",
        "--set",
        "model.decoder.params.drop_out=0.1",
    )
    assert code == 2
    assert "invalid parameters for decoder 'conv3d' at" in err and "model.decoder.params" in err
    assert "- resolution: Input should be 16, 32, 64 or 128 (got 48)" in err
    assert "- drop_out: unknown parameter (did you mean 'dropout'?)" in err


def test_wrongly_typed_parameter(capsys):
    code, _, err = run_cli(capsys, "validate", "enhanced_pix2vox", "--set", "model.fuser.params.hidden=wide")
    assert code == 2
    assert "- hidden: Input should be a valid integer" in err and "(got 'wide')" in err


def test_unknown_top_level_and_section_keys(tmp_path, capsys):
    path = tmp_path / "my.yaml"
    path.write_text(yaml.safe_dump({"base": "enhanced_pix2vox", "trian": {"epochs": 1}, "train": {"epoch": 3}}))
    code, _, err = run_cli(capsys, "validate", str(path))
    assert code == 2
    assert "invalid pipeline at" in err and "my.yaml" in err
    assert "- trian: unknown key (did you mean 'train'?)" in err
    assert "- train.epoch: unknown key (did you mean 'epochs'?)" in err


def test_nested_loss_terms_are_validated_with_their_path():
    with pytest.raises(PipelineError) as e:
        load_pipeline("enhanced_pix2vox", ["loss.params.terms.2.params.gama=2"])
    assert "loss.params.terms.2.params" in str(e.value)
    assert "gama: unknown parameter (did you mean 'gamma'?)" in str(e.value)
    with pytest.raises(PipelineError, match=r"unknown loss 'dise' at .*loss.params.terms.1.type"):
        load_pipeline("enhanced_pix2vox", ["loss.params.terms.1.type=dise"])


def test_import_paths_are_not_names():
    with pytest.raises(PipelineError, match="unknown encoder 'torchvision.models.resnet50'"):
        load_pipeline("enhanced_pix2vox", ["model.encoder.type=torchvision.models.resnet50"])


def test_debug_shows_the_traceback():
    with pytest.raises(PipelineError):
        main(["--debug", "validate", "enhanced_pix2vox", "--set", "model.fuser.type=nope"])


def test_overrides_parse_yaml_values_and_reach_any_field():
    spec = load_pipeline(
        "enhanced_pix2vox",
        [
            "train.epochs=3",
            "train.amp=false",
            "data.views=[front, top]",
            "postproc.0.params.sigma=0.5",
            "model.fuser.type=mean",
            "eval.threshold=0.4",
        ],
    )
    assert spec.train.epochs == 3 and spec.train.amp is False
    assert spec.data.views == ["front", "top"]
    assert spec.postproc[0].params["sigma"] == 0.5
    assert spec.model.fuser.type == "mean" and spec.eval.threshold == 0.4


@pytest.mark.parametrize(
    "override, message",
    [
        ("train.epochs", "--set expects key.path=value"),
        ("postproc.9.params.sigma=1", "postproc.9 is not an index of a list of 4 items"),
        ("train.epochs.x=1", "train.epochs holds a value, not a section"),
        ("data.views=[front, front]", "view 'front' is given more than once"),
        ("data.views=[frnt]", "unknown view 'frnt'"),
    ],
)
def test_bad_overrides(override, message):
    with pytest.raises(PipelineError, match=message.replace("[", r"\[").replace(".", r"\.")):
        load_pipeline("enhanced_pix2vox", [override])


def test_json_and_yaml_files_are_equivalent(tmp_path):
    data = {"base": "enhanced_pix2vox_cpu", "train": {"epochs": 2}}
    (tmp_path / "a.json").write_text(json.dumps(data))
    (tmp_path / "a.yaml").write_text(yaml.safe_dump(data))
    assert load_pipeline(tmp_path / "a.json").model_dump() == load_pipeline(tmp_path / "a.yaml").model_dump()


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(PipelineError, match="does not exist"):
        load_pipeline(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: [unclosed\n")
    with pytest.raises(PipelineError, match="bad.yaml is not valid YAML"):
        load_pipeline(bad)
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(PipelineError, match="must hold a mapping at the top level"):
        load_pipeline(tmp_path / "list.json")
    with pytest.raises(PipelineError, match=r"did you mean 'enhanced_pix2vox'\?"):
        load_pipeline("enhanced_pixvox")


def test_retyped_stage_drops_the_base_params(tmp_path):
    path = tmp_path / "mean.yaml"
    path.write_text("base: enhanced_pix2vox\nmodel: {fuser: {type: mean}}\n")
    assert load_pipeline(path).model.fuser.params == {}


def test_json_schema_covers_plugin_parameters(capsys):
    code, out, _ = run_cli(capsys, "schema")
    assert code == 0
    schema = json.loads(out)
    fuser = schema["properties"]["model"]["properties"]["fuser"]
    assert "attention" in fuser["properties"]["type"]["enum"]
    branch = next(b for b in fuser["allOf"] if b["if"]["properties"]["type"]["const"] == "attention")
    assert set(branch["then"]["properties"]["params"]["properties"]) == {"hidden", "dropout"}
    assert schema == pipeline_json_schema()


@pytest.mark.parametrize("name", sorted(get_registry().pipelines))
def test_every_shipped_pipeline_validates(name):
    spec = load_pipeline(name)
    assert spec.name == name and spec.model.encoder.type and spec.model.decoder.type


def test_a_stored_pipeline_with_a_retired_parameter_loads_at_its_old_default_only():
    stored = dump_pipeline(load_pipeline("recon_lift_cpu"))
    raw = yaml.safe_load(stored)
    # As a checkpoint written while the parameters existed stored them: every default spelled out.
    raw["model"]["fuser"]["params"]["interval_resolution"] = None
    raw["model"]["fuser"]["params"]["hits"] = "rays"
    raw["model"]["decoder"]["params"]["head_input"] = False
    assert dump_pipeline(load_pipeline_dict(raw, "best.pt")) == stored
    raw["model"]["fuser"]["params"]["hits"] = "map"
    with pytest.raises(PipelineError, match=r"parameter 'hits' was taken out of recon; this pipeline sets it to 'map'"):
        load_pipeline_dict(raw, "best.pt")
    del raw["model"]["fuser"]["params"]["hits"]
    raw["model"]["fuser"]["params"]["interval_resolution"] = 64
    with pytest.raises(
        PipelineError,
        match=r"fuser 'lift' at best.pt: model.fuser.params: parameter "
        r"'interval_resolution' was taken out of recon; this pipeline sets it to 64",
    ):
        load_pipeline_dict(raw, "best.pt")
    # A parameter that never existed is still refused as unknown.
    raw["model"]["fuser"]["params"] = {"interval_resolutoin": None}
    with pytest.raises(PipelineError, match="interval_resolutoin: unknown parameter"):
        load_pipeline_dict(raw, "best.pt")
