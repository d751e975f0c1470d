"""gains.h: the gain table as a C99 header, generated from gains.json alone.

One struct type per row (``lowg_row``, continuous SI units, the net as ``[6][3]`` centres,
``[6]`` widths and weights; an observer table's observer as its matrices, ``obs_a[7][7]``
and so on, ``LOWG_OBSERVER`` 1) and one array of rows by increasing load (``lowg_rows``,
effectively ``[LOWG_N_LOADS][6][3]`` centres); the shared constants as macros; an integer
format version (``LOWG_GAINS_FORMAT``) for ``#if``; the rig and run id and the mass range.
Real values are ``LOWG_REAL`` (double, or float with ``-DLOWG_FLOAT``), written as the
shortest decimal that reads back to the JSON's double (Python's repr) with the float
suffix pasted on in the float build, so the header compiles without a conversion warning
either way. The tuner's margins and scores stay in gains.json and gains.csv.
"""

import json
from collections.abc import Mapping

from lowg.core.errors import shown
from lowg.core.ids import is_rig_id, is_run_id
from lowg.rig.controllers import HIDDEN, INPUTS

from ..families import FAMILY
from ..table import CONTROLLER_COLUMNS, family_of

__all__ = ["ROW_SCALARS", "gains_header"]

# The scalar columns of a row (the net's arrays follow them in the struct); a family's
# part adds its scalars, then its matrices (tune.families).
ROW_SCALARS = tuple(k for k in CONTROLLER_COLUMNS if not k.startswith("rbf_"))
_NOTES = {  # what each scalar is, beside its unit
    "mass_kg": "load of the row", "kp_v_per_nm": "starting k_p", "ki_v_per_nm_s": "starting k_i",
    "kd_v_s_per_nm": "starting k_d",
    "derivative_filter_s": "time constant of the derivative's first-order filter (0: none)",
    "eta_p": "learning rate of k_p", "eta_i": "learning rate of k_i",
    "eta_d": "learning rate of k_d", "dead_zone_n": "tension error of the dead zone on k_i",
    "kp_min_v_per_nm": "learned k_p bounds", "kp_max_v_per_nm": "",
    "ki_min_v_per_nm_s": "learned k_i bounds", "ki_max_v_per_nm_s": "",
    "kd_min_v_s_per_nm": "learned k_d bounds", "kd_max_v_s_per_nm": "",
    "ff_accel_v_s2_per_m": "feed-forward on the measured load acceleration",
    "ff_velocity_v_s_per_m": "feed-forward on its integral",
}


def _notes(family: str) -> dict[str, str]:
    """The scalar fields of a row of ``family``, with their notes."""
    return {**{k: _NOTES[k] for k in ROW_SCALARS}, **FAMILY[family].c_scalars}


def _real(v: float) -> str:
    """A LOWG_REAL literal: the shortest round-trip decimal of the double."""
    text = repr(float(v))
    return f"-LOWG_R({text[1:]})" if text.startswith("-") else f"LOWG_R({text})"


def _c_string(s: str | None) -> str:
    """A C string literal of an id, a hash or the format name (printable ASCII without
    quotes or backslashes, which JSON's quoting leaves as they are)."""
    return json.dumps(s or "")


def _matrix(row: Mapping[str, float], prefix: str, rows: int, cols: int) -> str:
    return ("{" + ", ".join("{" + ", ".join(_real(row[f"{prefix}_{i}_{j}"]) for j in range(cols))
                            + "}" for i in range(rows)) + "}")


def _row(row: Mapping[str, float], family: str) -> str:
    part = [f"        .{prefix} = {_matrix(row, prefix, n, m)},"
            for prefix, n, m, _ in FAMILY[family].c_arrays]
    net = [*part, "        .rbf_centres = {"
           + ", ".join("{" + ", ".join(_real(row[f"rbf_centre_{j}_{i}"]) for i in range(INPUTS))
                       + "}" for j in range(HIDDEN)) + "},",
           "        .rbf_widths = {" + ", ".join(_real(row[f"rbf_width_{j}"])
                                              for j in range(HIDDEN)) + "},",
           "        .rbf_weights = {" + ", ".join(_real(row[f"rbf_weight_{j}"])
                                               for j in range(HIDDEN)) + "}"]
    return "\n".join([f"    {{  /* {row['mass_kg']:g} kg */",
                      *(f"        .{k} = {_real(row[k])}," for k in _notes(family)), *net,
                      "    }"])


def gains_header(doc: Mapping) -> str:
    """The text of gains.h for the lowg-gains document ``doc``."""
    if not is_rig_id(doc["rig_id"]) or not (doc["run_id"] is None or is_run_id(doc["run_id"])):
        # The ids go into a C comment and string literals: only a checked table gets here.
        raise ValueError(f"gains_header of a table whose ids are not checked: rig_id "
                         f"{shown(doc['rig_id'])}, run_id {shown(doc['run_id'])}")
    c, loop, rows = doc["controller"], doc["loop"], doc["rows"]
    family = family_of(doc)
    if family not in FAMILY:
        raise ValueError(f"gains_header of a table of no family lowg knows: {shown(family)}")
    notes = _notes(family)
    scalars = tuple(notes)
    limit = loop["voltage_limit_v"]
    units = doc["units"]
    fields = [f"    LOWG_REAL {k};  /* {units[k]}{', ' if note else ''}{note} */"
              for k, note in notes.items()]
    arrays = FAMILY[family].c_arrays
    fields += [f"    LOWG_REAL {prefix}[{n}][{m}];  /* SI, {note} */"
               for prefix, n, m, note in arrays]
    switches = [item for f in FAMILY.values() if f.c_macro is not None for item in (
        (f.c_macro, "1" if f.name == family else "0", f"1: the family {f.name}, {f.summary}"),
        *((f"LOWG_{key.upper()}", str(int(c.get(key, 0))), note)
          for key, note in f.c_constants.items()))]
    defines = [
        ("LOWG_SAMPLE_TIME_S", _real(c["sample_time_s"]), "s, the control period T_s"),
        ("LOWG_DRUM_RADIUS_M", _real(c["drum_radius_m"]),
         "m, r: the error is e = r (F_ref - F_m), N m"),
        ("LOWG_RBF_LEARNING_RATE", _real(c["rbf_learning_rate"]), "1, the identifier's eta"),
        ("LOWG_RBF_MOMENTUM", _real(c["rbf_momentum"]), "1, the identifier's alpha"),
        ("LOWG_RBF_MIN_WIDTH", _real(c["rbf_min_width"]), "1, widths are kept above this"),
        ("LOWG_DEAD_ZONE_RULE", f"LOWG_DEAD_ZONE_{c['dead_zone_rule'].upper()}",
         "docs/controller.md"),
        ("LOWG_DEAD_ZONE_SAMPLES", f"{int(c['dead_zone_samples'])}L", "samples, the counter K"),
        ("LOWG_VOLTAGE_LIMIT_V", "((LOWG_REAL)INFINITY)" if limit is None else _real(limit),
         "V, the computed voltage is clipped at +-this (anti-windup)"),
        ("LOWG_LOOP_DELAY_PERIODS", _real(loop["delay_periods"]),
         "control periods from sampling to the applied voltage"),
        ("LOWG_LOOP_FORCE_SENSOR_LAG_S", _real(loop["force_sensor_lag_s"]),
         "s, first-order lag of the force sensor"),
        ("LOWG_LOOP_ACCEL_SENSOR_LAG_S", _real(loop["accel_sensor_lag_s"]),
         "s, first-order lag of the accelerometer"),
        *switches,
        ("LOWG_N_LOADS", str(len(rows)), "rows, by increasing mass_kg"),
        ("LOWG_MASS_MIN_KG", _real(rows[0]["mass_kg"]), "kg, the first row's load"),
        ("LOWG_MASS_MAX_KG", _real(rows[-1]["mass_kg"]), "kg, the last row's load"),
    ]
    width = max(len(n) + len(v) for n, v, _ in defines) + 1
    lines = [
        f"/* gains.h: the gain table of rig {doc['rig_id']}, "
        f"{'run ' + doc['run_id'] if doc['run_id'] else 'a lowg tune candidate (no run id)'}.",
        f" * Generated by lowg from gains.json ({doc['format']}, content_sha256",
        f" * {doc['content_sha256']}); do not edit.",
        " *",
        " * SI units; the gains act on the sling-torque error e = r (F_ref - F_m) in N m.",
        " * Interpolation: at a load between two rows every field is linear in mass_kg;",
        " * a load outside LOWG_MASS_MIN_KG..LOWG_MASS_MAX_KG is refused (not validated).",
        " * Static stage: the gains learn only after the caller signals its end (the load set",
        " * free to move); the RBF identifier learns from the first sample.",
        " * The controller that reads this: lowg_controller.c (docs/controller.md).",
        " * LOWG_REAL is double, or float when compiled with -DLOWG_FLOAT.",
        " */",
        "#ifndef LOWG_GAINS_H", "#define LOWG_GAINS_H", "",
        "#include <math.h>  /* INFINITY */", "",
        f"#define LOWG_GAINS_FORMAT {int(doc['format'].rsplit('/', 1)[1])}  /* {doc['format']} */",
        f"#define LOWG_GAINS_FORMAT_NAME {_c_string(doc['format'])}",
        f"#define LOWG_GAINS_CONTENT_SHA256 {_c_string(doc['content_sha256'])}",
        f"#define LOWG_RIG_ID {_c_string(doc['rig_id'])}",
        f"#define LOWG_RUN_ID {_c_string(doc['run_id'])}  /* empty: a lowg tune candidate */",
        "",
        "#ifdef LOWG_FLOAT",
        "typedef float LOWG_REAL;",
        "#define LOWG_R(x) x##f",
        "#else",
        "typedef double LOWG_REAL;",
        "#define LOWG_R(x) x",
        "#endif", "",
        "#define LOWG_DEAD_ZONE_LITERAL 0  /* k_i back to its start at every sample in the zone */",
        "#define LOWG_DEAD_ZONE_COUNTER 1  /* ... after LOWG_DEAD_ZONE_SAMPLES in a row */",
        *(f"#define {n} {v}{' ' * (width - len(n) - len(v))} /* {note} */"
          for n, v, note in defines),
        f"#define LOWG_RBF_HIDDEN {HIDDEN}  /* neurons */",
        f"#define LOWG_RBF_INPUTS {INPUTS}  /* X = [du V, y N m, y(k-1) N m] */", "",
        "/* A translation unit that reads only some of the table must not warn about it. */",
        "#if defined(__GNUC__) || defined(__clang__)",
        "#define LOWG_UNUSED __attribute__((unused))", "#else", "#define LOWG_UNUSED", "#endif",
        "",
        "/* The scalar fields of a row, for code that treats them alike (interpolation). */",
        "#define LOWG_ROW_SCALARS(X) \\",
        *(f"    X({k}) \\" for k in scalars[:-1]), f"    X({scalars[-1]})", "",
        "/* The matrix fields of a row (its family's part): X(name, rows, columns). */",
        "#define LOWG_ROW_ARRAYS(X)" + "".join(f" \\\n    X({prefix}, {n}, {m})"
                                               for prefix, n, m, _ in arrays), "",
        "/* One load's controller: starting PID, learning, bounds, feed-forward, start net. */",
        "typedef struct {", *fields,
        "    LOWG_REAL rbf_centres[LOWG_RBF_HIDDEN][LOWG_RBF_INPUTS];  /* V, N m, N m */",
        "    LOWG_REAL rbf_widths[LOWG_RBF_HIDDEN];  /* 1 */",
        "    LOWG_REAL rbf_weights[LOWG_RBF_HIDDEN];  /* N m */",
        "} lowg_row;", "",
        "static const lowg_row lowg_rows[LOWG_N_LOADS] LOWG_UNUSED = {",
        ",\n".join(_row(r, family) for r in rows),
        "};", "",
        "#endif /* LOWG_GAINS_H */", ""]
    return "\n".join(lines)
