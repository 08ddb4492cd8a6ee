"""acados prints some messages from C whatever its print level: the solve runs with file
descriptor 1 on /dev/null (``solvers.acados.build._quiet_stdout``), and fd 1 is back after."""
from __future__ import annotations

import os

from solvers.acados.build import _LIBC, _quiet_stdout


def test_c_level_output_inside_is_dropped_and_stdout_is_restored(capfd):
    for round_ in range(2):  # the second reuses the /dev/null descriptor the first opened
        os.write(1, f"before {round_}\n".encode())
        with _quiet_stdout():
            os.write(1, b"dropped\n")
            _LIBC.printf(b"dropped from C stdio\n")
        os.write(1, f"after {round_}\n".encode())
    out = capfd.readouterr().out
    assert "dropped" not in out
    assert out.split() == ["before", "0", "after", "0", "before", "1", "after", "1"]
