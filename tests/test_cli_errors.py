"""The one-line error contract shared by ``asgpose`` and ``asgpose synth``."""

from __future__ import annotations

import pytest
import typer

from asgpose.cli_errors import EXIT_CHECK_FAILED, guard, run_tool
from asgpose.errors import UserError


class ConfigError(UserError):
    pass


class Stopped(Exception):
    def __init__(self, signum: int):
        super().__init__(f"stopped by {signum}")
        self.signum = signum


class Bar:
    closed = False

    def close(self):
        self.closed = True


def _raise(e: BaseException):
    def fn():
        raise e

    return fn


def _exit_and_err(capsys, fn, **kw) -> tuple[int, str]:
    with pytest.raises(typer.Exit) as info:
        guard(fn, **kw)
    return info.value.exit_code, capsys.readouterr().err


@pytest.fixture(autouse=True)
def _no_debug(monkeypatch):
    monkeypatch.delenv("ASGPOSE_DEBUG", raising=False)


def test_returns_the_value_when_nothing_fails():
    assert guard(lambda: 42) == 42


@pytest.mark.parametrize("user_errors", [(), (ConfigError,), (ValueError,)])
def test_user_errors_are_one_line_exit_2(capsys, user_errors):
    code, err = _exit_and_err(capsys, _raise(ConfigError("bad\n  key")), user_errors=user_errors)
    assert (code, err) == (2, "error: bad key\n")


def test_other_errors_name_their_type_exit_1(capsys):
    code, err = _exit_and_err(capsys, _raise(KeyError("x")), user_errors=(OSError,))
    assert (code, err) == (1, "error: KeyError: 'x'\n")


def test_signal_carrying_error_exits_128_plus_signum(capsys):
    code, err = _exit_and_err(capsys, _raise(Stopped(15)))
    assert (code, err) == (143, "error: stopped by 15\n")


def test_ctrl_c_exits_130_and_closes_the_bar_first(capsys):
    bar = Bar()
    code, err = _exit_and_err(capsys, _raise(KeyboardInterrupt()), bar=bar,
                              interrupted="interrupted (resume later)")
    assert (code, err, bar.closed) == (130, "error: interrupted (resume later)\n", True)


def test_typer_exit_passes_unchanged(capsys):
    code, err = _exit_and_err(capsys, _raise(typer.Exit(3)))
    assert (code, err) == (3, "")


def test_debug_env_lets_the_traceback_through(monkeypatch):
    monkeypatch.setenv("ASGPOSE_DEBUG", "1")
    with pytest.raises(KeyError):
        guard(_raise(KeyError("x")))


def test_every_layers_user_error_is_one_class_and_exit_codes_do_not_clash():
    """ConfigError, EvalError, ExportError are UserErrors (caught by class, not by name), and
    no asgpose exit code means something else in asgapp's table."""
    from asgapp.errors import ExitCode
    from asgexport.onnx_export import ExportError

    from asgpose.config import ConfigError as Cfg
    from asgpose.evaluate import EvalError

    assert all(issubclass(c, UserError) for c in (Cfg, EvalError, ExportError))
    assert EXIT_CHECK_FAILED not in {int(c) for c in ExitCode}


def test_run_tool_returns_the_exit_code_for_argparse_mains(capsys):
    assert run_tool(lambda: None) == 0

    def bad():
        raise OSError("disk\nfull")

    assert run_tool(bad, (OSError,)) == 2
    assert capsys.readouterr().err == "error: disk full\n"
    assert run_tool(bad) == 1  # not a declared user error: its type, exit 1
    assert capsys.readouterr().err == "error: OSError: disk full\n"

    def stop():
        raise KeyboardInterrupt

    assert run_tool(stop) == 130
    assert capsys.readouterr().err.count("\n") == 1
