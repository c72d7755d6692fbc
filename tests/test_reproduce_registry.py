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
    params = inspect.signature(study.reproduce).parameters
    # The command's options are exactly the keywords of the study's reproduce, with its defaults.
    assert [o.name for o in spec.options] == list(params)
    for option in spec.options:
        assert params[option.name].default == option.default, option.name
    # And the scenario's own defaults (the config dataclass the study runs).
    configs = [
        c
        for _, c in inspect.getmembers(study, dataclasses.is_dataclass)
        if c.__name__.endswith("StudyConfig")
    ]
    assert len(configs) == 1
    cfg = configs[0]()
    for option in spec.options:
        assert getattr(cfg, option.name) == option.default, option.name


@pytest.mark.parametrize("spec", STUDIES, ids=lambda s: s.command)
def test_the_command_shows_its_options(spec) -> None:
    res = CliRunner().invoke(app, ["reproduce", spec.command, "--help"], terminal_width=200)
    assert res.exit_code == 0, res.output
    assert spec.help.split(":")[0] in " ".join(res.output.split())
    for option in spec.options:
        assert "--" + option.name.replace("_", "-") in res.output
    bad = CliRunner().invoke(app, ["reproduce", spec.command, "--poses", "many"], terminal_width=200)
    assert bad.exit_code == 2 and "Invalid value for '--poses'" in bad.output
