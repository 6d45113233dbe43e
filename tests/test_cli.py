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
