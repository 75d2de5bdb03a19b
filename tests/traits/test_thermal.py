"""Sunny-leaf temperature and CWSI (docs/methods/traits.md#cwsi): energy balance, window,
targets, simulator."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from phenofuse.traits.thermal import (
    ThermalInputError,
    ThermalParams,
    WeatherMean,
    absorbed_shortwave_w_m2,
    cwsi,
    energy_balance_terms,
    reference_temperatures,
    reference_temperatures_from_targets,
    sunny_leaf_temperature_c,
    vpd_kpa,
    weather_window,
)


def test_hand_computed_example():
    # T_a = 25 °C, RH = 40 %, wind 2 m/s, direct (horizontal) 600 W/m², diffuse 100 W/m²,
    # sun zenith 30°, defaults (α 0.7, wind × 0.55, d = 0.05 m, ε 0.98, c = 100, r_aW/r_aH 0.93).
    # By hand:
    #   T = 298.15 K; ρ = 101325 / (287.058 · 298.15) = 1.18389 kg/m³; ρ c_p = 1195.73 J/m³/K
    #   λ = 2.501e6 − 2361 · 25 = 2.441975e6 J/kg; γ = 1010 · 101.325 / (0.622 λ) = 0.067376
    #   e_s = 0.6108 exp(17.27 · 25 / 262.3) = 3.16778 kPa; VPD = 0.6 e_s = 1.90067 kPa
    #   s = 4098 e_s / 262.3² = 0.188682 kPa/K
    #   u = 1.1 m/s; r_aH = 100 √(0.05/1.1) = 21.3201 s/m; r_aW = 0.93 r_aH = 19.8277 s/m
    #   r_R = ρ c_p / (4 · 0.98 · 5.670374e-8 · 298.15³) = 202.970 s/m
    #   r_HR = 1 / (1/21.3201 + 1/202.970) = 19.2935 s/m
    #   R_ni = 0.7 (600 / cos 30° · 0.5 + 100) = 0.7 (346.410 + 100) = 312.487 W/m²
    #   T_dry = 25 + 19.2935 · 312.487 / 1195.73 = 25 + 5.0421 = 30.042 °C
    #   T_wet = 25 + 19.2935 (19.8277 · 0.067376 · 312.487 − 1195.73 · 1.90067)
    #               / (1195.73 (0.067376 · 19.8277 + 0.188682 · 19.2935))
    #         = 25 + 19.2935 · (417.45 − 2272.69) / (1195.73 · 4.97622) = 25 − 6.0155 = 18.984 °C
    #   CWSI(24 °C) = (24 − 18.984) / (30.042 − 18.984) = 0.4536
    w = WeatherMean(25.0, 40.0, 2.0, 600.0, 100.0)
    e = energy_balance_terms(w, 30.0)
    # tolerances: the hand values are rounded to 5-6 significant digits
    assert e.rho_cp_j_m3_k == pytest.approx(1195.73, abs=0.01)
    assert e.gamma_kpa_k == pytest.approx(0.067376, abs=1e-6)
    assert e.vpd_kpa == pytest.approx(1.90067, abs=1e-5)
    assert e.slope_kpa_k == pytest.approx(0.188682, abs=1e-6)
    assert e.r_ah_s_m == pytest.approx(21.3201, abs=1e-4)
    assert e.r_r_s_m == pytest.approx(202.970, abs=1e-3)
    assert e.r_hr_s_m == pytest.approx(19.2935, abs=1e-4)
    assert e.r_ni_w_m2 == pytest.approx(312.487, abs=1e-3)
    t_wet, t_dry = reference_temperatures(w, 30.0, ThermalParams())
    assert t_dry == pytest.approx(30.042, abs=2e-3)
    assert t_wet == pytest.approx(18.984, abs=2e-3)
    assert cwsi(24.0, t_wet, t_dry) == pytest.approx(0.4536, abs=5e-4)


def test_vpd_and_absorbed_shortwave():
    # e_s(20 °C) = 0.6108 exp(17.27·20/257.3) = 2.33828 kPa;
    # 60 % RH -> VPD = 0.4 · 2.33828 = 0.93531 kPa
    assert vpd_kpa(20.0, 60.0) == pytest.approx(0.93531, abs=1e-5)
    assert vpd_kpa(20.0, 100.0) == 0.0
    np.testing.assert_allclose(
        vpd_kpa(np.array([20.0, 20.0]), np.array([0.0, 60.0])), [2.33828, 0.93531], atol=1e-5
    )
    # horizontal leaf: the beam on the leaf is the horizontal flux, whatever the zenith
    hor = ThermalParams(leaf_orientation="horizontal")
    assert absorbed_shortwave_w_m2(500.0, 100.0, 50.0, hor) == pytest.approx(0.7 * 600.0)
    # sun below the horizon: diffuse only
    assert absorbed_shortwave_w_m2(10.0, 20.0, 95.0) == pytest.approx(14.0)


def test_limits_wet_below_air_below_dry_and_cwsi_endpoints():
    p = ThermalParams()
    for ta, rh, wind, sdir, sz in [
        (25, 40, 2, 600, 30),
        (30, 20, 0.5, 700, 25),
        (15, 50, 4, 300, 60),
    ]:
        t_wet, t_dry = reference_temperatures(WeatherMean(ta, rh, wind, sdir, 80.0), sz, p)
        assert t_wet < ta < t_dry
        assert cwsi(t_wet, t_wet, t_dry) == pytest.approx(0.0, abs=1e-12)
        assert cwsi(t_dry, t_wet, t_dry) == pytest.approx(1.0, abs=1e-12)
        assert 0 < cwsi(0.5 * (t_wet + t_dry), t_wet, t_dry) < 1
    # more radiation -> hotter dry leaf; more wind -> references closer to the air
    w = WeatherMean(25.0, 40.0, 2.0, 600.0, 100.0)
    _, d1 = reference_temperatures(w, 30.0)
    _, d2 = reference_temperatures(WeatherMean(25.0, 40.0, 2.0, 800.0, 100.0), 30.0)
    w3, d3 = reference_temperatures(WeatherMean(25.0, 40.0, 6.0, 600.0, 100.0), 30.0)
    assert d2 > d1 > d3 > 25.0 and w3 < 25.0
    # finite dry resistance lies between the wet and the non-transpiring leaf
    t_wet, t_dry = reference_temperatures(w, 30.0)
    _, t_mid = reference_temperatures(w, 30.0, ThermalParams(dry_stomatal_resistance_s_m=200.0))
    assert t_wet < t_mid < t_dry
    # degenerate span -> NaN; arrays broadcast; not clipped above 1
    assert np.isnan(cwsi(20.0, 21.0, 21.0))
    np.testing.assert_allclose(cwsi(np.array([20.0, 25.0, 32.0]), 20.0, 30.0), [0.0, 0.5, 1.2])


def _weather(start: str, n: int, step_s: int = 20, tz: str | None = "Europe/Brussels"):
    t = pd.date_range(start, periods=n, freq=f"{step_s}s", tz=tz)
    i = np.arange(n, dtype=float)
    return pd.DataFrame(
        {
            "time": [x.isoformat() for x in t],
            "air_temperature_c": 20.0 + 0.01 * i,
            "relative_humidity_pct": 60.0 - 0.1 * i,
            "wind_speed_m_s": np.full(n, 2.0),
            "sw_direct_w_m2": 500.0 + i,
            "sw_diffuse_w_m2": np.full(n, 100.0),
            "precipitation_mm": np.zeros(n),
        }
    )


def test_weather_window_selection():
    w = _weather("2020-05-12 10:00:00", 60)  # 20 s records, 10:00:00 .. 10:19:40
    cap = pd.Timestamp("2020-05-12 10:10:00", tz="Europe/Brussels")
    m = weather_window(w, cap, minutes=5)
    # (10:05:00, 10:10:00] -> records 16..30 (10:05:20 .. 10:10:00), 15 records, mean index 23
    assert m.n_records == 15
    assert m.air_temperature_c == pytest.approx(20.23)
    assert m.relative_humidity_pct == pytest.approx(57.7)
    assert m.sw_direct_w_m2 == pytest.approx(523.0)
    assert m.start == cap - pd.Timedelta(minutes=5) and m.end == cap
    # same instant given in UTC selects the same records
    m_utc = weather_window(w, cap.tz_convert("UTC"), minutes=5)
    assert m_utc.n_records == 15 and m_utc.air_temperature_c == pytest.approx(20.23)
    # NaN values are skipped in the means
    w2 = w.copy()
    w2.loc[30, "air_temperature_c"] = np.nan
    assert weather_window(w2, cap).air_temperature_c == pytest.approx(20.225)
    # a capture before the table: typed error with reason
    with pytest.raises(ThermalInputError) as err:
        weather_window(w, pd.Timestamp("2020-05-12 09:00:00", tz="Europe/Brussels"))
    assert err.value.reason == "no_weather_in_window"
    with pytest.raises(ThermalInputError) as err:
        weather_window(w, pd.Timestamp("2020-05-12 10:10:00"))
    assert err.value.reason == "timezone_mismatch"
    with pytest.raises(ThermalInputError) as err:
        weather_window(w.drop(columns=["wind_speed_m_s"]), cap)
    assert err.value.reason == "missing_column"
    # naive table and naive time
    wn = _weather("2020-05-12 10:00:00", 60, tz=None)
    assert weather_window(wn, pd.Timestamp("2020-05-12 10:10:00")).n_records == 15


def test_reference_targets_and_sunny_leaves():
    rng = np.random.default_rng(3)
    img = (25.0 + rng.normal(0.0, 0.2, (40, 50))).astype(np.float32)
    wet = np.zeros((40, 50), bool)
    dry = np.zeros((40, 50), bool)
    wet[2:8, 2:8] = True
    dry[2:8, 40:46] = True
    img[wet] = 19.0
    img[dry] = 31.0
    img[3, 3] = 60.0  # a hot outlier on the wet target does not move the median
    leaves = np.zeros((40, 50), bool)
    leaves[20:30, 10:30] = True
    img[leaves] = 24.0
    img[20, 10] = np.nan  # NaN = no value, ignored
    t_wet, t_dry = reference_temperatures_from_targets(img, wet, dry)
    assert (t_wet, t_dry) == (19.0, 31.0)
    t = sunny_leaf_temperature_c(img, leaves)
    assert t == 24.0
    assert cwsi(t, t_wet, t_dry) == pytest.approx(5.0 / 12.0)
    with pytest.raises(ThermalInputError) as err:
        reference_temperatures_from_targets(img, np.zeros_like(wet), dry)
    assert err.value.reason == "empty_mask"
    with pytest.raises(ThermalInputError) as err:
        sunny_leaf_temperature_c(img, leaves[:, :10])
    assert err.value.reason == "shape_mismatch"


@pytest.mark.slow
def test_cwsi_of_simulated_sunlit_leaves_follows_water_stress():
    from phenofuse.simulate import simulate_capture
    from phenofuse.simulate.light import WAVELENGTHS
    from phenofuse.simulate.truth import capture_scalars

    values = {}
    for stress in (0.1, 0.8):
        cap = simulate_capture(
            resolution_scale=0.1,
            sensors=["thermal"],
            correspondence=False,
            seed=0,
            air_temperature_c=25.0,
            relative_humidity_pct=40.0,
            wind_speed_m_s=2.0,
            water_stress=stress,
        )
        summary, _ = capture_scalars(cap, master="thermal")
        ci = summary["cwsi_inputs"]
        z = cap.light.sun_zenith_deg
        dni = float(np.trapezoid(cap.light.direct_normal, WAVELENGTHS))
        dhi = float(np.trapezoid(cap.light.diffuse, WAVELENGTHS))
        w = WeatherMean(ci["air_temperature_c"], 40.0, 2.0, dni * np.cos(np.radians(z)), dhi)
        assert vpd_kpa(w.air_temperature_c, w.relative_humidity_pct) == pytest.approx(
            ci["vpd_kpa"], rel=1e-9
        )
        t_wet, t_dry = reference_temperatures(w, z)
        values[stress] = cwsi(ci["sunlit_leaf_temperature_c"], t_wet, t_dry)
    assert 0.0 <= values[0.1] < values[0.8] <= 1.0
    # the simulator's sunlit leaves warm by ~ 3.9 K between the two stresses while the
    # references stay put, so the gap is wide (measured 0.540 at 0.1 vs 0.897 at 0.8,
    # seed 0, scale 0.1); 0.2 leaves room for other seeds and scene noise
    assert values[0.8] - values[0.1] > 0.2
