"""The firmware folder: gains.h, the C99 reference controller against the simulator's
golden vectors in double and float, and `lowg firmware` (issue 12, items 2-4)."""

import dataclasses
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lowg.pipeline.config import DEFAULT_RIG_CONFIG
from lowg.rig.observer import ObserverSettings
from lowg.tune.export import gain_table, write_gains
from lowg.tune.firmware import write_firmware
from lowg.tune.firmware.golden import INPUTS, OUTPUTS
from lowg.tune.firmware.header import ROW_SCALARS
from lowg.tune.table import row_at

STRICT = ["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wfloat-conversion",
          "-Wdouble-promotion"]


def _other_controller(cfg):
    """Another rig and controller than the default: counter dead zone, other identifier
    settings, a derivative filter, drum, delay, sensor lags and drive limit."""
    rig = dataclasses.replace(
        cfg.rig, rig_id="test-rig-b",
        motor=dataclasses.replace(cfg.rig.motor, drum_radius_m=0.11),
        loop=cfg.rig.loop.replace(delay_periods=0.5, force_sensor_lag_s=0.002,
                                  accel_sensor_lag_s=0.0005, voltage_limit_v=60.0))
    learning = dataclasses.replace(cfg.controller.rbf_pid, rbf_learning_rate=0.1,
                                   rbf_momentum=0.1, min_width=0.5, dead_zone_rule="counter",
                                   dead_zone_samples=40)
    return rig, dataclasses.replace(cfg.controller, rbf_pid=learning)


@pytest.fixture(scope="module")
def folders(cfg, hand_schedule, tmp_path_factory):
    """Firmware folders of four tables: the default rig's with three rows (literal dead
    zone, all gains learning) and another rig's with two (see _other_controller), each
    also with a disturbance observer (c: the default rig's, d: the other's, whose half a
    period of delay splits the observer's voltage input)."""
    rig_b, ctrl_b = _other_controller(cfg)
    observer = ObserverSettings(10.0, 0.4, 2.0)
    tables = {
        "a": gain_table(hand_schedule((10.0, 30.0, 50.0)), cfg.rig, cfg.controller,
                        run_id="20261215T000000Z-0badcafe"),
        "b": gain_table(hand_schedule((15.0, 35.0), eta=(10.0, 20.0, 50.0), dead_zone_n=0.3,
                                      filter_s=3e-4, rig=rig_b, controller=ctrl_b),
                        rig_b, ctrl_b, run_id=None),
        "c": gain_table(hand_schedule((10.0, 30.0, 50.0), eta=(0.0, 5.0, 0.0),
                                      observer=observer), cfg.rig, cfg.controller,
                        run_id="20261215T000000Z-0badcafe"),
        "d": gain_table(hand_schedule((15.0, 35.0), eta=(10.0, 20.0, 50.0), dead_zone_n=0.3,
                                      filter_s=3e-4, rig=rig_b, controller=ctrl_b,
                                      observer=observer), rig_b, ctrl_b, run_id=None)}
    out = {}
    for name, doc in tables.items():
        d = tmp_path_factory.mktemp(f"firmware-{name}") / "fw"
        folder = write_firmware(doc, d, rig=cfg.rig, scenarios=cfg.scenarios,
                                simulator=cfg.simulator, sensors=cfg.sensors, seed=7)
        out[name] = (doc, folder)
    return out


def _make_test(d: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-s", "-C", str(d), "test"], capture_output=True, text=True,
                          check=False)


@pytest.mark.parametrize("name", ["a", "b", "c", "d"])
def test_make_test_matches_the_simulator_in_double_and_stays_close_in_float(folders, name):
    # Must show 1 and 2, both builds with -std=c99 -Wall -Wextra -Werror -pedantic
    # -Wfloat-conversion -Wdouble-promotion: every vector (each row in the paper's case,
    # the sweep and the step to m g, and each halfway load) passes in double within 1e-9
    # relative over the whole trace (here: to the last bit), and stays stable in float.
    # The float's largest voltage difference: rounding gives ~1e-6 of the trace's voltage,
    # a dead-zone decision that falls the other way near its edge ~1e-4 (docs/controller.md);
    # 1e-3 would be a float build that computes something else.
    doc, folder = folders[name]
    n = 4 * len(doc["rows"]) - 1
    assert len(folder.vectors) == n
    run = _make_test(folder.path)
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stderr == ""
    lines = run.stdout.splitlines()
    assert f"double: {n} passed, 0 failed" in lines
    assert f"float: {n} passed, 0 failed" in lines
    double = [float(x) for x in re.findall(r"^double: PASS .*max \|diff\| (\S+) V", run.stdout,
                                           re.M)]
    assert double == [0.0] * n
    single = re.search(r"^float: largest voltage difference from lowg's simulator (\S+) V "
                       r"\((\S+) of", run.stdout, re.M)
    assert 0 < float(single[2]) < 1e-3


def test_the_vectors_exercise_learning_the_dead_zone_and_the_voltage_limit(folders):
    # Golden vectors that never moved a gain or met the limit would not check them.
    doc, folder = folders["b"]
    traces = {v: np.loadtxt(folder.path / "vectors" / f"{v}.csv", delimiter=",", skiprows=6)
              for v in folder.vectors}
    col = {name: i for i, name in enumerate(INPUTS + OUTPUTS)}.__getitem__
    for gain in OUTPUTS[1:]:  # k_p, k_i, k_d learned in the paper's case at the first row
        assert np.ptp(traces["15kg_paper"][:, col(gain)]) > 0
    assert traces["15kg_step"][:, col("controller_voltage_v")].max() == doc["loop"][
        "voltage_limit_v"]
    paper = traces["15kg_paper"]
    error = np.abs(paper[:, col("reference_n")] - paper[:, col("tension_measured_n")])
    inside = error <= doc["rows"][0]["dead_zone_n"]
    assert 0.1 < inside.mean() < 0.99


def test_a_vector_off_by_more_than_the_tolerance_fails(folders, tmp_path):
    # The checker can fail: one voltage moved by 1e-8 of itself in one vector.
    _, folder = folders["a"]
    d = tmp_path / "fw"
    shutil.copytree(folder.path, d)
    path = d / "vectors" / "30kg_paper.csv"
    lines = path.read_text().splitlines()
    cols = lines[3000].split(",")
    v = (INPUTS + OUTPUTS).index("controller_voltage_v")
    cols[v] = repr(float(cols[v]) * (1 + 1e-8))
    lines[3000] = ",".join(cols)
    path.write_text("\n".join(lines) + "\n")
    run = _make_test(d)
    assert run.returncode != 0
    assert f"double: {len(folder.vectors) - 1} passed, 1 failed" in run.stdout
    assert re.search(r"^double: FAIL vectors/30kg_paper\.csv", run.stdout, re.M)


@pytest.mark.parametrize("precision", [[], ["-DLOWG_FLOAT"]])
def test_the_header_compiles_alone_and_reads_back_every_row(folders, tmp_path, precision):
    # gains.h alone, as the main file, in double and float: no warning; #if on the format
    # version; in double a program prints every field of every row equal to gains.json.
    doc, folder = folders["a"]
    d = folder.path
    subprocess.run([*STRICT, *precision, "-fsyntax-only", "-x", "c", str(d / "gains.h")],
                   check=True)
    fields = [*ROW_SCALARS, *(f"rbf_centres[{j}][{i}]" for j in range(6) for i in range(3)),
              *(f"rbf_widths[{j}]" for j in range(6)), *(f"rbf_weights[{j}]" for j in range(6))]
    body = "\n".join(f'        printf("%.17g\\n", (double)lowg_rows[k].{f});' for f in fields)
    src = tmp_path / "read.c"
    src.write_text('#include <stdio.h>\n#include "gains.h"\n'
                   "#if LOWG_GAINS_FORMAT != 3\n#error wrong format\n#endif\n"
                   f"int main(void) {{\n    int k;\n    puts(LOWG_RIG_ID);\n"
                   f"    for (k = 0; k < LOWG_N_LOADS; k++) {{\n{body}\n    }}\n"
                   "    return 0;\n}\n")
    exe = tmp_path / "read"
    subprocess.run([*STRICT, *precision, "-I", str(d), str(src), "-o", str(exe), "-lm"],
                   check=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == doc["rig_id"]
    names = [*ROW_SCALARS, *(f"rbf_centre_{j}_{i}" for j in range(6) for i in range(3)),
             *(f"rbf_width_{j}" for j in range(6)), *(f"rbf_weight_{j}" for j in range(6))]
    want = [r[n] for r in doc["rows"] for n in names]
    got = [float(v) for v in out[1:]]
    if precision:
        np.testing.assert_allclose(got, want, rtol=2**-24)
    else:
        assert got == want
    header = (d / "gains.h").read_text()
    assert "score" not in header
    assert "margin" not in header
    assert "29.400000000000002" not in header


def test_the_c_interpolation_is_the_tables_rule(folders, tmp_path):
    # lowg_row_at against tune.export.row_at at seeded loads (seed 12), at the rows and
    # the ends, to the last bit; outside the rows (and NaN) refused.
    doc, folder = folders["a"]
    rng = np.random.default_rng(12)
    masses = [10.0, 30.0, 50.0, *rng.uniform(10.0, 50.0, 20)]
    outside = ["9.999999", "50.000001", "(double)NAN"]
    calls = "\n".join(f"    show({float(m)!r});" for m in masses)
    calls += "\n" + "\n".join(f"    printf(\"%d\\n\", lowg_row_at(&row, {m}));" for m in outside)
    body = " ".join(f'printf("%.17g\\n", row.{k});' for k in ROW_SCALARS)
    src = tmp_path / "interp.c"
    src.write_text('#include <math.h>\n#include <stdio.h>\n#include "lowg_controller.h"\n'
                   "static lowg_row row;\n"
                   f"static void show(double m) {{ if (lowg_row_at(&row, m) == LOWG_OK) {{ {body}"
                   ' printf("%.17g\\n", row.rbf_centres[4][1]); } }\n'
                   f"int main(void) {{\n{calls}\n    return 0;\n}}\n")
    exe = tmp_path / "interp"
    subprocess.run([*STRICT, "-I", str(folder.path), str(src),
                    *(str(folder.path / f) for f in ("lowg_controller.c", "lowg_observer.c")),
                    "-o", str(exe), "-lm"], check=True)
    out = [float(v) for v in subprocess.run([str(exe)], capture_output=True, text=True,
                                            check=True).stdout.split()]
    per = len(ROW_SCALARS) + 1
    for k, m in enumerate(masses):
        want = row_at(doc, m)
        assert out[k * per:(k + 1) * per] == [want[c] for c in ROW_SCALARS] + [
            want["rbf_centre_4_1"]], m
    assert out[len(masses) * per:] == [-1.0] * len(outside)


def _lowg(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lowg", *args], capture_output=True,
                          text=True, check=False)


def _tree(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_controller_settings_in_the_config_do_not_change_an_exported_table(cfg, hand_schedule,
                                                                          tmp_path):
    # Must show 3: `lowg firmware` on one table with the default config and with every
    # [controller] setting changed after tuning writes the same folder, byte for byte:
    # the header and the golden runs of the simulator's controller come from the table.
    write_gains(hand_schedule((20.0, 40.0)), tmp_path / "tune", rig=cfg.rig,
                controller=cfg.controller, run_id=None, provenance={})
    text = DEFAULT_RIG_CONFIG.read_text()
    head, rest = text.split("[controller]", 1)
    section, tail = rest.split("[loop]", 1)
    for key, value in (("sample_time_s", "0.0005"), ("kp_v_per_nm", "7.0"),
                       ("ki_v_per_nm_s", "50.0"), ("kd_v_s_per_nm", "0.0"),
                       ("derivative_filter_s", "0.01"), ("rbf_learning_rate", "0.5"),
                       ("rbf_momentum", "0.3"), ("eta_p", "1.0"), ("eta_i", "1.0"),
                       ("eta_d", "1.0"), ("dead_zone_n", "2.0"), ("dead_zone_samples", "3"),
                       ("dead_zone_rule", '"counter"'), ("kp_max", "6.0"), ("ki_max", "0.5"),
                       ("kd_max", "1.0"), ("min_width", "0.1")):
        section, n = re.subn(rf"^{key} = \S+", f"{key} = {value}", section, flags=re.M)
        assert n == 1, key
    other = tmp_path / "other.toml"
    other.write_text(f"{head}[controller]{section}[loop]{tail}")
    runs = {}
    for name, config in (("default", DEFAULT_RIG_CONFIG), ("other", other)):
        run = _lowg("firmware", "--gains", str(tmp_path / "tune" / "gains.json"), "--out",
                    str(tmp_path / name), "--config", str(config))
        assert run.returncode == 0, run.stderr
        runs[name] = _tree(tmp_path / name)
    assert runs["default"] == runs["other"]
    assert (tmp_path / "default" / "gains.h").read_bytes() == (
        tmp_path / "tune" / "gains.h").read_bytes()


def test_lowg_firmware_refuses_to_replace_another_folder(folders, tmp_path):
    keep = tmp_path / "mine"
    keep.mkdir()
    (keep / "notes.txt").write_text("mine")
    gains = tmp_path / "gains.json"
    gains.write_text((folders["a"][1].path / "gains.json").read_text())
    run = _lowg("firmware", "--gains", str(gains), "--out", str(keep))
    assert run.returncode == 2
    assert run.stderr == (f"lowg: error: {keep}: exists and is not a lowg firmware folder; "
                          "not replaced\n")
    assert _tree(keep) == {"notes.txt": b"mine"}
