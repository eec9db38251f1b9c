"""A third-party CANopen master drives ``ehs drive-sim``: canopen's own ``BaseNode402``, over
the socketcand-style server (``--socketcand-port``), with canopen's periodic PDO sending (the
path python-can-remote 0.3.0 breaks: ``TypeError`` in its cyclic task's ``modify_data``).

References: the drive's own object dictionary read back by SDO (statusword 0x6041, velocity
actual value 0x606C), and CiA 402's statusword pattern of *operation enabled*.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time

import pytest

canopen = pytest.importorskip("canopen")

from ehs_control.driver import cia402  # noqa: E402
from ehs_control.driver.canopen402 import default_eds  # noqa: E402
from ehs_sim.stack.drive_server import CHANNEL  # noqa: E402


def _until(condition, seconds: float = 10.0) -> None:
    end = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.02)


@pytest.fixture
def drive_sim_socketcand():
    """``ehs drive-sim`` with its bus also served socketcand-style; yields the port."""
    cmd = [sys.executable, "-m", "ehs_sim.cli.main", "drive-sim", "--port", "0",
           "--socketcand-port", "0", "--quiet", "--duration", "300"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = None
        for line in proc.stdout:
            found = re.search(r"socketcand: .*host='127\.0\.0\.1', port=(\d+)", line)
            if found:
                port = int(found.group(1))
                break
        assert port, proc.stderr.read()[-2000:]
        yield port
    finally:
        proc.terminate()
        proc.wait(30)


def test_canopens_base_node_402_drives_ehs_drive_sim(drive_sim_socketcand) -> None:
    net = canopen.Network()
    net.connect(
        interface="socketcand", host="127.0.0.1", port=drive_sim_socketcand, channel=CHANNEL
    )
    try:
        node = canopen.BaseNode402(5, str(default_eds()))
        net.add_node(node)
        node.nmt.state = "PRE-OPERATIONAL"
        _until(lambda: int(node.sdo[0x1000].raw) & 0xFFFF == 402)
        for pdo, indices in ((node.tpdo[1], (0x6041, 0x6064)), (node.rpdo[1], (0x6040, 0x60FF))):
            pdo.read()
            pdo.clear()
            for index in indices:
                pdo.add_variable(index)
            pdo.trans_type = 1  # synchronous
            pdo.enabled = True
            pdo.save()
        node.setup_402_state_machine(read_pdos=False)
        node.op_mode = "CYCLIC SYNCHRONOUS VELOCITY"
        net.sync.start(0.005)
        node.nmt.state = "OPERATIONAL"
        rpdo = node.rpdo[1]
        rpdo["Controlword"].raw = 0
        rpdo["Target velocity"].raw = 0
        rpdo.start(0.005)  # canopen's periodic sending
        node.state = "OPERATION ENABLED"
        assert cia402.state_of(int(node.sdo[0x6041].raw)) == cia402.ENABLED
        rpdo["Target velocity"].raw = 25000  # 25 V at 1000 units per volt
        rpdo.transmit()  # the periodic task's data updated (modify_data)
        _until(lambda: int(node.sdo[0x606C].raw) == 25000)
        rpdo.stop()
        net.sync.stop()
    finally:
        net.disconnect()


def test_a_bad_socketcand_port_is_refused_naming_it() -> None:
    cmd = [sys.executable, "-m", "ehs_sim.cli.main", "drive-sim", "--port", "0", "--quiet"]
    done = subprocess.run(
        [*cmd, "--socketcand-port", "-1", "--duration", "1"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2 and "--socketcand-port -1" in done.stderr
    assert "Traceback" not in done.stderr
