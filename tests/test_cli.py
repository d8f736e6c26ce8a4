"""The ``handover`` command line: discovery of sub-commands, exit codes, readable errors."""

from handover.clients.cli.commands.ctl import _state_line
from handover.clients.cli.main import EXIT_USAGE, build_parser, main
from handover.proto.messages import Counters, Lifecycle, Motion, RobotState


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


def test_ctl_without_a_daemon_says_so(capsys, zenoh_endpoint):
    from conftest import zenoh_peer

    session = zenoh_peer(listen=[zenoh_endpoint])
    try:
        code = main(["ctl", "--robot", "nobody_here", "--connect", zenoh_endpoint, "status"])
    finally:
        session.close()
    err = capsys.readouterr().err
    assert code == EXIT_USAGE
    assert "no daemon answers handover/nobody_here/rpc/status" in err


def test_ctl_rejects_a_malformed_joint_goal(capsys, zenoh_endpoint):
    code = main(["ctl", "--connect", zenoh_endpoint, "move", "0,zero,1"])
    assert code == EXIT_USAGE
    assert "is not a comma-separated list of numbers" in capsys.readouterr().err


def _state(counters: Counters) -> RobotState:
    return RobotState(seq=1, t=0.0, lifecycle=Lifecycle.ACTIVE, motion=Motion.IDLE,
                      q=(0.0,) * 6, dq=(0.0,) * 6, ddq=(0.0,) * 6, counters=counters)


def test_watch_line_shows_bad_robot_packets_once_there_are_any():
    assert "packets" not in _state_line(_state(Counters(ticks=5, missed_replies=2)))
    line = _state_line(_state(Counters(foreign_packets=12, malformed_packets=3,
                                       stale_statuses=1)))
    assert line.endswith("packets foreign 12 malformed 3 missed 0 stale 1")
