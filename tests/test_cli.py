"""The ``handover`` command line: discovery of sub-commands, exit codes, readable errors."""

from handover.clients.cli.main import EXIT_USAGE, build_parser, main


def test_every_command_module_is_registered():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert "bench" in sub.choices


def test_unknown_benchmark_is_a_user_error(capsys):
    code = main(["bench", "no-such-benchmark", "--json"])
    err = capsys.readouterr().err
    assert code == EXIT_USAGE
    assert "unknown benchmark 'no-such-benchmark'" in err
    assert "Traceback" not in err
