import importlib

import pytest

from albatross import cli


def test_every_listed_command_is_registered_by_its_module():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == {n for names in cli.COMMANDS.values() for n in names}
    for module, names in cli.COMMANDS.items():
        p = cli.build_parser([names[0]])
        sub = next(a for a in p._actions if a.dest == "command")
        assert set(sub.choices) == set(names), module
        importlib.import_module(module)


def test_unknown_command_is_an_error(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["no-such-command"])
    assert e.value.code == 2
    assert "no-such-command" in capsys.readouterr().err


def test_bad_input_is_one_line_not_a_traceback(capsys, tmp_path):
    bad = tmp_path / "v.toml"
    bad.write_text("[lateral]\nkp = 'fast'\n")
    assert cli.main(["fly", "--inprocess", "--vehicle-config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "lateral.kp" in err
    assert "error" in err and "Traceback" not in err


def test_a_command_whose_extra_is_missing_names_the_extra(capsys, monkeypatch):
    # A companion computer installs the package without PyTorch and JSBSim (docs/deploy.md):
    # a simulator command there says which extra to install, in one line.
    def _run(args):
        raise ModuleNotFoundError("No module named 'jsbsim'", name="jsbsim")

    parser = cli.build_parser(["sitl"])
    monkeypatch.setattr(cli, "build_parser", lambda argv: parser)
    parser._subparsers._group_actions[0].choices["sitl"].set_defaults(func=_run)
    assert cli.main(["sitl"]) == 2
    err = capsys.readouterr().err
    assert "`sitl` needs jsbsim" in err and "albatross-uav[sim]" in err and "Traceback" not in err


def test_a_missing_module_of_no_extra_is_not_hidden(monkeypatch):
    parser = cli.build_parser(["sitl"])
    monkeypatch.setattr(cli, "build_parser", lambda argv: parser)

    def _run(args):
        raise ModuleNotFoundError("No module named 'nonesuch'", name="nonesuch")

    parser._subparsers._group_actions[0].choices["sitl"].set_defaults(func=_run)
    with pytest.raises(ModuleNotFoundError):
        cli.main(["sitl"])
