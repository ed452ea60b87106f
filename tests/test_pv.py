"""Tests of nnems.data.pv, the PV fit figure, and the committed raw data."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nnems.data.profiles import validate_hourly
from nnems.data.pv import (
    cec_crosscheck,
    fit_panel_line,
    panel_power,
    pv_fit_summary,
    read_panel_table,
)
from nnems.data.readers import InputDataError, read_plain_csv
from nnems.figures.pv_fit import plot_pv_fit

RAW = Path(__file__).resolve().parents[1] / "data" / "raw"
PANEL_TABLE = RAW / "pv_panel_spr305e.csv"


@pytest.fixture(scope="module")
def table() -> pd.DataFrame:
    return read_panel_table(PANEL_TABLE)


# --- panel table and fit -----------------------------------------------------------------


def test_panel_table_has_the_papers_41_points(table: pd.DataFrame) -> None:
    assert list(table.columns) == ["irr_W_m2", "p_panel_W"]
    assert table["irr_W_m2"].tolist() == [25.0 * i for i in range(41)]
    assert table["p_panel_W"].iloc[[0, 24, 40]].tolist() == [0.0, 182.0, 305.2]


def test_fit_gives_the_papers_coefficients(table: pd.DataFrame) -> None:
    fit = fit_panel_line(table)
    assert round(fit.c1, 4) == 0.3072
    assert round(fit.c2, 4) == -2.1944
    assert fit.r2 > 0.9999


def test_fit_is_frozen(table: pd.DataFrame) -> None:
    fit = fit_panel_line(table)
    with pytest.raises(AttributeError):
        fit.c1 = 1.0  # type: ignore[misc]


def test_panel_table_with_three_columns_raises(tmp_path: Path) -> None:
    path = tmp_path / "panel.csv"
    path.write_text("irradiance [W/m2],p_panel [W],x\n0,0.0,1\n")
    with pytest.raises(InputDataError, match="expected 2 columns"):
        read_panel_table(path)


def test_panel_table_not_increasing_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "panel.csv"
    path.write_text("irradiance [W/m2],p_panel [W]\n0,0.0\n50,13.9\n25,6.7\n")
    with pytest.raises(InputDataError, match="line 4: irradiance is not strictly increasing"):
        read_panel_table(path)


def test_panel_table_negative_power_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "panel.csv"
    path.write_text("irradiance [W/m2],p_panel [W]\n0,-1.0\n25,6.7\n")
    with pytest.raises(InputDataError, match="line 2: p_panel_W is negative"):
        read_panel_table(path)


# --- panel_power -------------------------------------------------------------------------


def test_panel_power_is_zero_at_night() -> None:
    assert panel_power(np.array([0.0, -5.0]), 0.3072, -2.1944).tolist() == [0.0, 0.0]


def test_panel_power_is_never_negative_at_dim_light() -> None:
    # 5 W/m2 gives 0.3072 * 5 - 2.1944 < 0 on the line.
    assert panel_power(5.0, 0.3072, -2.1944) == 0.0


def test_panel_power_is_the_line_in_daylight() -> None:
    assert panel_power(500.0, 0.3072, -2.1944) == pytest.approx(151.4056)


def test_panel_power_keeps_a_pandas_index_and_nan() -> None:
    irr = pd.Series([np.nan, 100.0], index=pd.date_range("2020-05-01", periods=2, freq="h"))
    power = panel_power(irr, 0.3072, -2.1944)
    assert power.index.equals(irr.index)
    assert np.isnan(power.iloc[0])


# --- CEC cross-check ---------------------------------------------------------------------


def test_cec_model_agrees_with_the_table_within_3_percent(table: pd.DataFrame) -> None:
    # Found: largest deviation -1.28 W at 450 W/m2; largest relative -2.5 % at 50 W/m2.
    cec = cec_crosscheck(table)
    assert abs(cec["max_rel_dev"]) < 0.03
    assert abs(cec["max_abs_dev_W"]) < 2.0


def test_cec_model_matches_the_table_at_stc(table: pd.DataFrame) -> None:
    cec = cec_crosscheck(table)
    assert cec["p_mp_W"][-1] == pytest.approx(305.2, abs=0.1)
    assert cec["p_mp_W"][0] == 0.0


def test_cec_unknown_module_lists_candidates(table: pd.DataFrame) -> None:
    with pytest.raises(KeyError, match="SunPower_SPR_305E_WHT_D"):
        cec_crosscheck(table, module="SunPower_SPR_305E_WHT_X")


def test_summary_has_fit_and_crosscheck(table: pd.DataFrame) -> None:
    summary = pv_fit_summary(table)
    assert set(summary) == {"c1", "c2", "r2", "max_abs_err_W", "cec_crosscheck"}
    assert summary["cec_crosscheck"]["at_irr_W_m2"] == 450.0


# --- figure ------------------------------------------------------------------------------


def test_figure_is_a_reproducible_png(table: pd.DataFrame, tmp_path: Path) -> None:
    fit, cec = fit_panel_line(table), cec_crosscheck(table)
    first = plot_pv_fit(table, fit, cec, out=tmp_path / "a.png").read_bytes()
    second = plot_pv_fit(table, fit, cec, out=tmp_path / "b.png").read_bytes()
    assert first[:8] == b"\x89PNG\r\n\x1a\n"
    assert first == second


# --- committed raw data ------------------------------------------------------------------


@pytest.mark.parametrize(
    "name",
    [
        "irradiance_trondheim_2020-05.csv",
        "irradiance_trondheim_2020-05_dark.csv",
        "load_trondheim_2020-05.csv",
        "pv_panel_spr305e.csv",
        "kerber_landnetz_kabel_1.json",
    ],
)
def test_committed_file_matches_its_manifest_sha256(name: str) -> None:
    manifest = pd.read_csv(RAW / "MANIFEST.csv").set_index("file")
    digest = hashlib.sha256((RAW / name).read_bytes()).hexdigest()
    assert digest == manifest.loc[name, "sha256"]


def validate_committed(name: str, quantity: str) -> tuple[pd.Series, list[str]]:
    path = RAW / name
    series, unit = read_plain_csv(path)
    return validate_hourly(
        series,
        unit,
        name=quantity,
        path=path,
        quantity=quantity,
        period_start=pd.Timestamp("2020-05-01T00:00Z"),
        period_end=pd.Timestamp("2020-06-01T00:00Z"),
        max_gap_hours=0,
    )


def test_committed_irradiance_passes_validation_for_may() -> None:
    series, repairs = validate_committed("irradiance_trondheim_2020-05.csv", "irradiance")
    assert repairs == []
    assert len(series) == 745
    # Trondheim in May: dark around local midnight; on a 45 deg south plane the clear noons
    # reach about 1000 W/m2, which the paper's "about 80 kW" per DG needs.
    assert series["2020-05-15T23:00Z"] == 0.0
    assert 900.0 < series.max() < 1200.0


def test_the_default_month_is_brighter_than_the_dark_one() -> None:
    """The TRY month (mean clear-sky index 0.64) against Sand Point's (0.44): about half as
    much energy again on the panels, with clear noons alike."""
    default, _ = validate_committed("irradiance_trondheim_2020-05.csv", "irradiance")
    dark, _ = validate_committed("irradiance_trondheim_2020-05_dark.csv", "irradiance")
    assert 1.4 < default.sum() / dark.sum() < 1.7
    assert abs(default.max() - dark.max()) < 100.0


def test_committed_load_passes_validation_with_the_papers_range() -> None:
    series, repairs = validate_committed("load_trondheim_2020-05.csv", "load")
    assert repairs == []
    assert series.min() == 0.85
    assert series.max() == 1.5


def test_panel_table_in_cp1252_is_read(tmp_path):
    # A spreadsheet export on Windows writes the header's superscript two as byte 0xb2.
    table = tmp_path / "panel.csv"
    table.write_bytes(
        "irradiance [W/m\u00b2],p_panel [W]\n0,0.0\n500,151.1\n1000,305.2\n".encode("cp1252")
    )
    frame = read_panel_table(table)
    assert frame["p_panel_W"].tolist() == [0.0, 151.1, 305.2]


def test_gzipped_panel_table_is_named(tmp_path):
    import gzip

    table = tmp_path / "panel.csv"
    table.write_bytes(gzip.compress(b"irradiance [W/m2],p_panel [W]\n0,0.0\n"))
    with pytest.raises(InputDataError, match=r"panel\.csv: not a text file: gzip"):
        read_panel_table(table)
