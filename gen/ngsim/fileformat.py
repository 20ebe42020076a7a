"""NGSIM's file format: the raw columns, the export's extra columns, the no-headway code and the
recording clock, shared by the readers (:mod:`gen.ngsim.read`) and the writer (:mod:`gen.ngsim.write`).

The clock: ``Global_Time`` is epoch milliseconds and ``Global_Time - 100 * Frame_ID`` is constant
within a period (its start); the start, in Pacific daylight time (UTC-7 on both recording days),
names the NGSIM period that starts within 5 minutes of it.
"""

from __future__ import annotations

from sumo_scenarios.periods import period_names

PDT_OFFSET_MS = -7 * 3600 * 1000  # both recording days fall in daylight saving time

RAW_COLUMNS = [
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X",
    "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding",
    "Following", "Space_Headway", "Time_Headway",
]
EXPORT_EXTRA = ["O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement", "Location"]
LOCATIONS = {"i-80": "i80", "us-101": "us101", "i80": "i80", "us101": "us101"}
NO_HEADWAY = 9999.99

# Recording dates at local midnight, ms since epoch (UTC), for the raw-format export.
RECORDING_DAY_MS = {"i80": 1113350400000, "us101": 1118793600000}  # 2005-04-13, 2005-06-15 (UTC 00:00)


def period_from_start(location: str, start_ms: int) -> str | None:
    """NGSIM period whose start is within 5 minutes of ``start_ms`` (epoch ms), 12-hour clock."""
    local_min = ((start_ms + PDT_OFFSET_MS) // 60000) % (24 * 60)
    for name in period_names(location):
        hh, mm = int(name[:2]), int(name[2:4])
        for h24 in (hh, hh + 12):
            if abs(local_min - (h24 * 60 + mm)) <= 5:
                return name
    return None


def period_start_ms(location: str, period: str) -> int:
    """Epoch ms of frame 0 of an NGSIM period (pm for I-80, am for US-101), for the export."""
    hh, mm = int(period[:2]), int(period[2:4])
    if location == "i80":
        hh += 12
    return RECORDING_DAY_MS[location] - PDT_OFFSET_MS + (hh * 60 + mm) * 60000
