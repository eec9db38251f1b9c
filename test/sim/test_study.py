"""``ehs study`` on a reduced grid: every cell ran with its settings, and a cell's numbers are
those of the same run made directly."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from ehs_control.core.params import load_config
from ehs_sim.core.engine import simulate
from ehs_sim.studies.grids import MISMATCHES, grid, run_grid


def test_mismatch_study_on_a_reduced_grid(tmp_path: Path) -> None:
    base = load_config([], ["run.duration=0.3"])
    rows = run_grid("mismatch", base, tmp_path, laws=["pid"], jobs=1, plots=True)
    assert len(rows) == len(MISMATCHES) * 2  # cells x trajectories
    with (tmp_path / "study.csv").open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(rows) and (tmp_path / "study.png").stat().st_size > 0
    doc = json.loads((tmp_path / "study.json").read_text())
    beta = next(r for r in doc["cells"] if r["cell"] == "beta -30%" and r["trajectory"] == "low")
    assert beta["settings"] == {"plant.beta": pytest.approx(0.7 * base["plant"]["beta"])}
    direct = simulate(base.replace({"controller.law": "pid", "trajectory.kind": "low",
                                    "plant.beta": 0.7 * base["plant"]["beta"]}))  # fmt: skip
    assert beta["rmse_deg"] == pytest.approx(direct.metrics()["rmse_deg"], rel=1e-12)
    together = dict(grid("mismatch", base))["all together"]
    assert set(together) == {"plant.beta", "plant.inertia", "plant.leak_coefficient",
                             "plant.viscous_friction", "plant.coulomb_friction"}  # fmt: skip


def test_noise_study_grid() -> None:
    cells = dict(grid("noise", load_config([])))
    assert cells["noise off"] == {"plant.noise.enabled": False}
    assert cells["noise 1e-13"]["plant.noise.power"] == 1e-13
    for bits in (12, 14, 16, 18, 20):  # the encoder cells: quantisation alone, noise off
        assert cells[f"{bits}-bit encoder"] == {
            "plant.noise.enabled": False,
            "plant.noise.quantisation_bits": bits,
        }
    assert len(cells) == 1 + 6 + 5


def test_rate_study_grid_and_a_reduced_run(tmp_path: Path) -> None:
    """The rate study: 10, 5, 2, 1, 0.5 kHz with noise on and off, plant step = control period;
    a cell's numbers are those of the same run made directly at that period."""
    cells = dict(grid("rate", load_config([])))
    assert len(cells) == 10
    assert cells["1 kHz"] == {
        "plant.period": 1e-3, "controller.period": 1e-3, "plant.noise.enabled": True
    }  # fmt: skip
    assert cells["0.5 kHz, noise off"]["plant.period"] == 2e-3
    assert not cells["0.5 kHz, noise off"]["plant.noise.enabled"]
    base = load_config([], ["run.duration=0.3"])
    rows = run_grid("rate", base, tmp_path, laws=["ofnbsmc"], jobs=1, plots=True)
    assert len(rows) == 10 * 2 and (tmp_path / "study.png").stat().st_size > 0
    cell = next(r for r in rows if r["cell"] == "1 kHz" and r["trajectory"] == "high")
    direct = simulate(base.replace({"controller.law": "ofnbsmc", "trajectory.kind": "high",
                                    **cells["1 kHz"]}))  # fmt: skip
    assert cell["rmse_deg"] == pytest.approx(direct.metrics()["rmse_deg"], rel=1e-12)


def test_noise_study_on_a_reduced_grid_runs_the_encoder_cells(tmp_path: Path) -> None:
    """A short noise study of one law: the quantisation cells run with their settings, and a
    cell's numbers are those of the same run made directly."""
    base = load_config([], ["run.duration=0.2"])
    rows = run_grid("noise", base, tmp_path, laws=["pid"], jobs=1, plots=True)
    assert len(rows) == 12 * 2 and (tmp_path / "study.png").stat().st_size > 0
    cell = next(r for r in rows if r["cell"] == "12-bit encoder" and r["trajectory"] == "high")
    assert cell["settings"]["plant.noise.quantisation_bits"] == 12
    direct = simulate(base.replace({"controller.law": "pid", "trajectory.kind": "high",
                                    "plant.noise.enabled": False,
                                    "plant.noise.quantisation_bits": 12}))  # fmt: skip
    assert cell["rmse_deg"] == pytest.approx(direct.metrics()["rmse_deg"], rel=1e-12)
    assert cell["max_abs_u_v"] == pytest.approx(direct.metrics()["max_abs_u_v"], rel=1e-12)
    off = next(r for r in rows if r["cell"] == "noise off" and r["trajectory"] == "high")
    assert cell["rmse_deg"] != off["rmse_deg"]  # 12 bits (1.5e-3 rad) does change the run


#: each law's RMSE [deg] at noise power 1e-13 rad^2 s, 20 s, measured at commit 97e5d21
RMSE_1E13 = {
    "low": {"pid": 4.0847, "eso-bsmc": 0.34079, "dual-eso-bsmc": 0.11739, "ofnbsmc": 0.10739,
            "model-bsc": 0.02108},
    "high": {"pid": 6.8360, "eso-bsmc": 0.66997, "dual-eso-bsmc": 0.22958, "ofnbsmc": 0.18663,
             "model-bsc": 0.04230},
}  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("trajectory", ["low", "high"])
def test_every_law_is_stable_at_a_16_bit_encoder_noise(trajectory: str) -> None:
    """Noise power 1e-13 rad^2 s (std 3.2e-5 rad): every law's default finishes 20 s in range,
    valid, within 10 % of its measured RMSE (C4 with the spec's full dx3d did not finish: it
    diverged at 11.7 s on the low trajectory)."""
    from ehs_control.core.params import LAW_NAMES

    base = load_config([], ["plant.noise.power=1e-13", f"trajectory.kind={trajectory}"])
    for law in LAW_NAMES:
        result = simulate(base.replace({"controller.law": law}))
        assert result.stopped_early is None, (law, result.stopped_early)
        m = result.metrics()
        assert m["valid"], (law, m["verdict_reasons"])
        measured = RMSE_1E13[trajectory][law]
        assert 0.9 * measured <= m["rmse_deg"] <= 1.1 * measured, (law, m["rmse_deg"])
