"""``ghost dashboard``: binds to 127.0.0.1 unless told otherwise; refuses a missing workspace in one line."""

from __future__ import annotations

import pytest

from dashboards.cli import server_command
from ghost_logs.cli.main import main
from tests.dashboards.server import dashboard, listening_addresses


@pytest.mark.slow
def test_dashboard_listens_on_localhost_only_by_default(template_ws, tmp_path):
    with dashboard(template_ws, log=tmp_path / "server.log") as (proc, port):
        addrs = listening_addresses(proc)
    assert ("127.0.0.1", port) in addrs
    assert all(ip == "127.0.0.1" for ip, p in addrs if p == port), addrs


@pytest.mark.slow
def test_stopping_the_command_stops_its_server(template_ws, tmp_path):
    """SIGTERM to `ghost dashboard` (what a service manager sends) takes the streamlit server with it."""
    import psutil

    with dashboard(template_ws, log=tmp_path / "server.log") as (proc, _port):
        servers = [c for c in psutil.Process(proc.pid).children(recursive=True) if "streamlit" in " ".join(c.cmdline())]
        assert servers
    _gone, alive = psutil.wait_procs(servers, timeout=20)
    assert not alive, [p.cmdline() for p in alive]


@pytest.mark.slow
def test_ctrl_c_stops_the_server_and_exits_130_without_a_traceback(template_ws, tmp_path):
    """Ctrl-C in a terminal: SIGINT to the whole foreground group, the command and its server."""
    import os
    import signal

    import psutil

    log = tmp_path / "server.log"
    # a terminal's child has SIGINT at its default; a suite started in the background (nohup, &) has
    # it ignored, and an ignored SIGINT is inherited: give the command the terminal's disposition
    try:
        before = signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:
        pytest.skip("signals can be set from the main thread only")
    try:
        with dashboard(template_ws, log=log) as (proc, _port):
            servers = [c for c in psutil.Process(proc.pid).children(recursive=True)
                       if "streamlit" in " ".join(c.cmdline())]
            os.killpg(proc.pid, signal.SIGINT)
            assert proc.wait(timeout=30) == 130
    finally:
        signal.signal(signal.SIGINT, before)
    _gone, alive = psutil.wait_procs(servers, timeout=20)
    assert not alive and "Traceback" not in log.read_text(), log.read_text()[-2000:]


def test_host_is_passed_only_when_asked(tmp_path):
    cmd = server_command(tmp_path)
    assert cmd[cmd.index("--server.address") + 1] == "127.0.0.1"
    cmd = server_command(tmp_path, host="0.0.0.0", port=9000)
    assert cmd[cmd.index("--server.address") + 1] == "0.0.0.0"
    assert cmd[cmd.index("--server.port") + 1] == "9000"
    assert cmd[cmd.index("--workspace") + 1] == str(tmp_path.resolve())


def test_missing_workspace_is_one_line(tmp_path, capsys):
    assert main(["dashboard", "-w", str(tmp_path / "nowhere")]) == 2
    err = "\n".join(line for line in capsys.readouterr().err.splitlines() if "warning: command group" not in line)
    assert err.startswith("ghost: error: workspace") and "does not exist" in err and len(err.splitlines()) == 1


def test_every_server_option_is_one_streamlit_knows():
    """Each ``--section.option`` the server is started with exists in this Streamlit (an unknown one
    would make ``streamlit run`` refuse to start) and parses to what we meant."""
    from streamlit import config

    cmd = server_command("ws")
    opts = {a[2:]: cmd[i + 1] for i, a in enumerate(cmd[:cmd.index("--")]) if a.startswith("--")}
    known = config.get_config_options()
    assert set(opts) <= set(known), set(opts) - set(known)
    assert opts["runner.postScriptGC"] == "false" and known["runner.postScriptGC"].type is bool
