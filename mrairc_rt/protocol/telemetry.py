"""The telemetry layout (docs/protocol.md, "Telemetry"): topics, the per-sample columns of a ``tel`` block, the
``seg`` codes."""

from __future__ import annotations

TOPIC_TEL = b"tel"
TOPIC_EVT = b"evt"
TOPIC_STATS = b"stats"
TOPICS = (TOPIC_TEL, TOPIC_EVT, TOPIC_STATS)

#: Per-sample telemetry columns, in order (float columns, then the two int columns).
FLOAT_COLUMNS = ("t", "y_d", "y", "u", "y_m1", "y_m2", "kd", "kt", "eps1", "eps2", "e2")
INT_COLUMNS = ("seg", "scan")
COLUMNS = FLOAT_COLUMNS + INT_COLUMNS

#: Values of the ``seg`` column: what produced the sample's reference.
SEG_HOLD, SEG_MOVE, SEG_SCAN_HOLD, SEG_RASTER, SEG_FAULT, SEG_STOPPING = 0, 1, 2, 3, 4, 5
SEG_NAMES = {SEG_HOLD: "hold", SEG_MOVE: "move", SEG_SCAN_HOLD: "scan_hold", SEG_RASTER: "raster",
             SEG_FAULT: "fault", SEG_STOPPING: "stopping"}


_SEG = ", ".join(f"{k} {v}" for k, v in SEG_NAMES.items())
#: units (UDUNITS spelling; "1" = dimensionless) and descriptions of the sample columns (docs/protocol.md, "tel";
#: the gains' units follow from the loop in control/discrete.py: u += Ts kd v, y_track += Ts kt e2)
COLUMN_INFO = {
    "seq": ("1", "sequence number of the sample (ticks since the loop started)"),
    "t": ("s", "time since the loop started, at the start of the cycle"),
    "y_d": ("um", "reference position"),
    "y": ("um", "measured position"),
    "u": ("V", "drive written (amplifier output)"),
    "y_m1": ("um", "damping reference model output"),
    "y_m2": ("um", "tracking reference model output"),
    "kd": ("V/(um*s)", "damping gain of the active controller"),
    "kt": ("1/s", "tracking gain of the active controller"),
    "eps1": ("um", "model-following error y - y_m1"),
    "eps2": ("um", "model-following error y - y_m2"),
    "e2": ("um", "tracking error y_d - y"),
    "seg": ("1", f"what produced the reference: {_SEG}"),
    "scan": ("1", "id of the scan the sample belongs to (0 = none)"),
}


def block_seq_range(block: dict) -> tuple[int, int]:
    """(first, one past last) sequence numbers of a telemetry block."""
    s0 = int(block["seq0"])
    return s0, s0 + int(block["n"])
