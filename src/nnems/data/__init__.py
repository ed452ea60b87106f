"""Input data: readers of raw hourly files, their validation, the 5-minute profiles, and the
PV panel line fitted to the module table (docs/model/data.md, docs/model/pv.md)."""
