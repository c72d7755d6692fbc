"""Each kind's ``reproduce`` study is found through the registry (issue 20): its command, options and
defaults come from :attr:`pkmcal.robots.base.Kind.study`, and they are the study's own."""

from __future__ import annotations

import dataclasses
import importlib
import inspect

import pytest
from typer.testing import CliRunner

from pkmcal.cli import app
from pkmcal.robots import get_kind, kinds

STUDIES = [get_kind(k).study for k in kinds() if get_kind(k).study is not None]


def test_the_deltas_have_their_studies() -> None:
    assert {"delta", "linear-delta"} <= {s.command for s in STUDIES}  # the HEXA's: tests/test_hexa.py


@pytest.mark.parametrize("spec", STUDIES, ids=lambda s: s.command)
def test_options_and_defaults_are_the_studys(spec) -> None:
    study = importlib.import_module(spec.module)
    # The command's options are fields of the scenario the study runs, with its defaults.
    members = inspect.getmembers(study, dataclasses.is_dataclass)
    configs = [c for _, c in members if c.__name__.endswith("StudyConfig")]
    assert len(configs) == 1
    cfg = configs[0]()
    fields = {f.name for f in dataclasses.fields(cfg)}
    for option in spec.options:
        assert option.name in fields, option.name
        assert getattr(cfg, option.name) == option.default, option.name
        assert type(getattr(cfg, option.name)) is type(option.default), option.name


@pytest.mark.parametrize("spec", STUDIES, ids=lambda s: s.command)
def test_the_command_shows_its_options(spec) -> None:
    res = CliRunner().invoke(app, ["reproduce", spec.command, "--help"], terminal_width=200)
    assert res.exit_code == 0, res.output
    assert spec.help.split(":")[0] in " ".join(res.output.split())
    for option in spec.options:
        assert "--" + option.name.replace("_", "-") in res.output
    bad = CliRunner().invoke(app, ["reproduce", spec.command, "--poses", "many"], terminal_width=200)
    assert bad.exit_code == 2 and "Invalid value for '--poses'" in bad.output
