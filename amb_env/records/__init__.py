"""Records: what a rig records: one schema, three file formats, and a ground-truth sidecar.

Record schema (:class:`MeasurementRecord`, schema id ``amb-record/1``)
--------------------------------------------------------------------

=============== ============================ ======= =========================================
field           type / shape                 unit    meaning
=============== ============================ ======= =========================================
``fs``          float > 0                    Hz      sample rate
``test_signal`` float64 (N, 4)               A       excitation added to the current reference
``displacement`` float64 (N, 4)              m       measured rotor displacement per axis
``current``     float64 (N, 4)               A       control current (deviation from bias)
``speed_rpm``   float >= 0, or float64 (N,)  rpm     shaft speed (constant, or per sample)
``channels``    dict group -> 4 names        --      axis names per group, default
                                                     ``("x1", "y1", "x2", "y2")``
``units``       dict                         --      must be ``{"test_signal": "A",
                                                     "displacement": "m", "current": "A",
                                                     "fs": "Hz", "speed": "rpm"}``
``metadata``    dict, JSON-serialisable      --      free description (rig, operator, ...)
=============== ============================ ======= =========================================

Columns are in the order of the channel names (by default :data:`amb_env.channels.AXES`).
All arrays must be finite and have the same N >= :data:`MIN_SAMPLES`. ``channels`` and
``metadata`` may be omitted in a file (defaults apply); every other field is required.

File formats (chosen by extension)
----------------------------------
``.npz``
    Arrays under the field names, ``fs`` and ``speed_rpm`` as 0-d/1-d float arrays,
    ``channels``/``units``/``metadata`` as JSON text (0-d str arrays), ``schema``.
    Read with ``allow_pickle=False``.
``.mat``
    MATLAB v5 (``scipy.io.savemat``): N x 4 doubles, ``fs`` and ``speed_rpm`` doubles
    (speed as N x 1 if per sample), ``units`` a struct of char, ``channels`` a struct of
    cell arrays of char, ``metadata_json`` and ``schema`` char.
``.csv``
    Header lines ``# key: value`` for ``schema``, ``n_samples``, ``fs`` (Python repr),
    ``speed_rpm`` (a number, or ``column`` for a per-sample ``speed_rpm`` column),
    ``units``, ``channels``, ``metadata`` (JSON); then the column row
    ``t_s,u_x1,u_y1,u_x2,u_y2,x_x1,...,i_y2[,speed_rpm]`` and one row per sample written
    with ``%.17g`` (exact float64 round trip). ``t_s = n / fs`` is informational; its
    spacing must match ``fs``.

Ground truth (:class:`RecordTruth`, ``<name>.truth.json``, schema ``amb-truth/1``)
    ``{"schema", "n_samples", "segments": [{"start_sample", "stop_sample", "state",
    "severity_start", "severity_end"}, ...], "extra": {...}}``. Segments are contiguous,
    cover ``0 .. n_samples`` (stop exclusive), ``state`` is one of
    :data:`amb_env.channels.FAULT_STATES`, and the severity ramps linearly from
    ``severity_start`` at ``start_sample`` to ``severity_end`` at ``stop_sample - 1``.

Reading caps the declared size (``max_bytes``, default 2 GiB, :mod:`amb_env.records.sizes`:
an .npz's member sizes and array headers, a .mat's variable tags, are checked before
anything is decompressed) and warns
(:class:`RecordWarning`) about unknown fields, naming the known ones.
:func:`check_plausible` (:mod:`amb_env.records.plausibility`) checks a record against a rig
(sample rate, test signal on the analysis grid, amplitudes within air gap and bias).

Writing is atomic (:mod:`amb_env._io`: temporary file in the same directory, fsync,
``os.replace``). Reading
validates everything above and raises :class:`RecordError` naming the file, the field,
the value found and the fix.
"""

from __future__ import annotations

from amb_env.records.formats import read_record, write_record
from amb_env.records.plausibility import Plausibility, check_plausible, resample_record
from amb_env.records.schema import (
    EXTENSIONS,
    GROUPS,
    KNOWN_FIELDS,
    MAX_BYTES,
    MIN_SAMPLES,
    SCHEMA,
    TRUTH_SCHEMA,
    UNIT_FACTORS,
    UNITS,
    MeasurementRecord,
    RecordError,
    RecordWarning,
)
from amb_env.records.truth import RecordTruth, TruthSegment, read_truth, truth_path_for, write_truth

__all__ = ["EXTENSIONS", "GROUPS", "KNOWN_FIELDS", "MAX_BYTES", "MIN_SAMPLES", "SCHEMA", "TRUTH_SCHEMA", "UNITS",
           "UNIT_FACTORS", "MeasurementRecord", "Plausibility", "RecordError", "RecordTruth", "RecordWarning",
           "TruthSegment", "check_plausible", "read_record", "read_truth", "resample_record", "truth_path_for",
           "write_record", "write_truth"]
