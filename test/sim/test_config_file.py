"""config/ehs.yaml is ``ehs config``'s output, byte for byte, after its three header lines."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EHS = Path(sys.prefix) / "bin" / "ehs"


def test_config_file_is_ehs_config_output_byte_for_byte() -> None:
    """Every section in order, every key with its order, default, type, range and description
    (the comment column): a change to any of them shows here."""
    text = (ROOT / "config" / "ehs.yaml").read_bytes()
    header, body = text.split(b"\n", 3)[:3], text.split(b"\n", 3)[3]
    assert all(line.startswith(b"# ") for line in header)
    out = subprocess.run([str(EHS), "config"], capture_output=True, check=True, timeout=120)
    assert out.stdout == body
    assert out.stderr == b""
