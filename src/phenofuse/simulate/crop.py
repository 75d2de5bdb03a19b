"""A documented simple crop-response model of winter wheat for the digital twin.

The model is deliberately simple and monotone so that imaging traits have a known cause:

* **Development.** Thermal time TT (°C·d, base 0 °C, capped at 35 °C) from sowing; BBCH
  stage is a piecewise-linear function of TT (:data:`BBCH_TT`).
* **Nitrogen.** The N available at a stage is the soil supply (40 kgN/ha) plus every dose
  applied before it (tillering at BBCH 28, stem elongation at 30, flag leaf at 39). Its
  effect is the saturating response ``f(N) = 1 - exp(-N / 90)``.
* **Shoots / ears.** Shoots per m² rise from the plant density to
  ``plants * (1 + 2.2 * f(N_tillering))`` by BBCH 30, then regress to the fertile share
  ``0.55 + 0.25 f(N_stem)``: the ear density.
* **Leaf area.** Green LAI follows a logistic rise with TT to a peak
  ``LAI_max = 1.4 + 4.4 f(N)`` at flag leaf, then senescence that starts at flowering and
  is faster without fungicide.
* **Height.** ``H_max = 0.62 + 0.30 f(N)`` m, logistic in TT centred on BBCH 37.
* **Chlorophyll.** ``Cab = 22 + 38 f(N_recent)`` µg/cm² (fades with senescence).
* **Dry matter.** ``DM_max = 6 + 12 f(N)`` t/ha, logistic in TT; %N on the dilution curve
  ``%N = NNI * 5.35 DM^-0.442`` (4.4 % below 1.55 t/ha), ``NNI = 0.3 + 0.9 f(N)``
  (capped at 1.25); N content = %N × DM × 10 kgN/ha.
* **Disease.** Lesion cover on leaves grows after BBCH 39 with a severity
  ``0.25 * (1 - protection)``; each fungicide application protects for 350 °C·d.
* **Yield.** ``ears × 38 grains × TKW`` with TKW 45 g reduced by disease.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from datetime import date, timedelta

import numpy as np

#: (BBCH, thermal time °C·d from sowing) milestones of a Belgian winter wheat.
BBCH_TT = np.array(
    [
        (0, 0.0),
        (10, 150.0),
        (21, 450.0),
        (28, 850.0),
        (30, 1000.0),
        (32, 1120.0),
        (37, 1260.0),
        (39, 1330.0),
        (55, 1520.0),
        (65, 1680.0),
        (75, 1920.0),
        (85, 2180.0),
        (89, 2350.0),
    ]
)

SOIL_N_KG_HA = 40.0
N_HALF = 90.0


def tt_from_bbch(bbch: float) -> float:
    """Thermal time (°C·d from sowing) at which a BBCH stage is reached."""
    return float(np.interp(bbch, BBCH_TT[:, 0], BBCH_TT[:, 1]))


def bbch_from_tt(tt: float) -> float:
    """BBCH stage at a thermal time (°C·d from sowing)."""
    return float(np.interp(tt, BBCH_TT[:, 1], BBCH_TT[:, 0]))


def daily_mean_temperature(day: date, seed: int = 0) -> float:
    """Climatological daily mean air temperature at Gembloux (°C) plus seeded weather noise.

    ``T = 10.3 - 7.4 cos(2 pi (doy - 20) / 365.25) + noise(sd 2 °C)``.
    """
    doy = day.timetuple().tm_yday
    rng = np.random.default_rng([seed, day.toordinal()])
    return float(10.3 - 7.4 * np.cos(2 * np.pi * (doy - 20) / 365.25) + rng.normal(0, 2.0))


def thermal_time(sowing: date, day: date, seed: int = 0) -> float:
    """Degree-days (base 0 °C, capped at 35 °C) from sowing to ``day`` (°C·d)."""
    n = (day - sowing).days
    temps = [daily_mean_temperature(sowing + timedelta(days=i), seed) for i in range(max(n, 0))]
    return float(np.sum(np.clip(temps, 0.0, 35.0)))


def date_of_stage(sowing: date, bbch: float, seed: int = 0) -> date:
    """First day on which the thermal time from sowing reaches the stage's milestone."""
    target = tt_from_bbch(bbch)
    tt, day = 0.0, sowing
    while tt < target:
        tt += min(max(daily_mean_temperature(day, seed), 0.0), 35.0)
        day += timedelta(days=1)
    return day


def _f(n: float) -> float:
    return 1.0 - np.exp(-n / N_HALF)


def _logistic(x: float, centre: float, width: float) -> float:
    return float(1.0 / (1.0 + np.exp(-(x - centre) / width)))


@dataclass
class CropState:
    """Agronomic state of one plot at one date (truth of the crop model).

    Units: densities per m², LAI m²/m², height m, chlorophyll µg/cm², DM t/ha, N kgN/ha.
    """

    thermal_time: float
    bbch: float
    plant_density: float
    shoot_density: float
    ear_density: float
    lai: float
    green_lai: float
    height: float
    chlorophyll: float
    dry_matter: float
    n_concentration: float
    n_content: float
    nni: float
    lesion_cover: float
    senescence: float
    water_stress: float
    yield_t_ha: float
    ear_ripeness: float
    n_available: float

    def as_dict(self) -> dict[str, float]:
        """Plain dict of the state."""
        return {k: float(v) for k, v in asdict(self).items()}


def critical_n_concentration(dry_matter: float) -> float:
    """Critical N concentration (%) of the dilution curve at a dry matter (t/ha).

    ``%Nc = 5.35 DM^-0.442`` above 1.55 t/ha and 4.4 % below (Justes et al. 1994).
    """
    return 4.4 if dry_matter < 1.55 else float(5.35 * dry_matter**-0.442)


def fungicide_protection(fungicide: str, tt: float) -> float:
    """Protection 0..1 at thermal time ``tt`` given the BBCH stages of application.

    Each application protects fully for 350 °C·d, then decays linearly over 200 °C·d.
    """
    if not fungicide:
        return 0.0
    prot = 0.0
    for s in str(fungicide).replace(" ", "").split("-"):
        if not s:
            continue
        t0 = tt_from_bbch(float(s))
        if tt < t0:
            continue
        age = tt - t0
        prot = max(prot, 1.0 if age < 350 else max(0.0, 1.0 - (age - 350) / 200.0))
    return prot


def crop_state(
    tt: float,
    n_inputs: tuple[float, float, float],
    fungicide: str = "32-39-65",
    plant_density: float = 275.0,
    water_stress: float = 0.1,
) -> CropState:
    """Crop state at a thermal time for one treatment.

    Parameters
    ----------
    tt
        Thermal time from sowing (°C·d).
    n_inputs
        N doses (kgN/ha) at tillering, stem elongation and flag leaf (thesis tables 2-5).
    fungicide
        BBCH stages of fungicide applications joined by ``-`` (``""`` = none).
    plant_density
        Plants per m² (sowing density × emergence).
    water_stress
        0 (well watered) .. 1 (no transpiration), drives leaf temperature.
    """
    bbch = bbch_from_tt(tt)
    n_t, n_s, n_f = (float(x) for x in n_inputs)
    n_avail = SOIL_N_KG_HA + (n_t if bbch >= 28 else 0) + (n_s if bbch >= 30 else 0)
    n_avail += n_f if bbch >= 39 else 0
    f_till = _f(SOIL_N_KG_HA + n_t)
    f_stem = _f(SOIL_N_KG_HA + n_t + n_s)
    f_all = _f(n_avail)
    f_final = _f(SOIL_N_KG_HA + n_t + n_s + n_f)

    # shoots: tillering between BBCH 21 and 30, regression to fertile shoots by heading
    max_shoots = plant_density * (1 + 2.2 * f_till)
    grow = np.clip((tt - tt_from_bbch(21)) / (tt_from_bbch(30) - tt_from_bbch(21)), 0, 1)
    shoots = plant_density + (max_shoots - plant_density) * grow
    fertile = 0.55 + 0.25 * f_stem
    ears = max_shoots * fertile
    regress = np.clip((tt - tt_from_bbch(30)) / (tt_from_bbch(55) - tt_from_bbch(30)), 0, 1)
    shoots = shoots + (ears - shoots) * regress
    ear_density = ears if bbch >= 51 else 0.0

    disease_age = max(0.0, tt - tt_from_bbch(39))
    # lesions grow on unprotected tissue: integrate the lack of protection over time
    unprot = 0.0
    if disease_age > 0:
        ts = np.linspace(tt_from_bbch(39), tt, 40)
        unprot = float(np.mean([1 - fungicide_protection(fungicide, t) for t in ts]))
    lesion = 0.25 * unprot * min(1.0, disease_age / 600.0)

    lai_max = 1.4 + 4.4 * f_all
    rise = _logistic(tt, 1150.0, 130.0)
    sen_start = tt_from_bbch(65)
    speed = 1.0 + 1.5 * lesion / 0.25
    senescence = float(np.clip((tt - sen_start) / (tt_from_bbch(89) - sen_start) * speed, 0, 1))
    senescence = max(senescence, float(np.clip((tt - tt_from_bbch(85)) / 170.0, 0, 1)))
    lai = max(0.15, lai_max * rise * (0.15 + 0.85 * (1 - 0.3 * senescence)))
    green_lai = lai * (1 - senescence) * (1 - lesion)

    h_max = 0.62 + 0.30 * f_stem
    height = 0.08 + (h_max - 0.08) * _logistic(tt, tt_from_bbch(37), 90.0)

    cab = (22.0 + 38.0 * f_all) * (1 - 0.9 * senescence)

    dm_max = 6.0 + 12.0 * f_final
    dm = 0.2 + dm_max * _logistic(tt, 1500.0, 220.0)
    nni = min(1.25, 0.3 + 0.9 * f_all)
    nc = critical_n_concentration(dm)
    n_conc = nni * nc
    n_content = n_conc * dm * 10.0

    tkw = 45.0 * (1 - 1.2 * 0.25 * (1 - fungicide_protection(fungicide, tt_from_bbch(75))))
    # grains/m2 x g per 1000 grains -> g/m2 -> t/ha (1 g/m2 = 0.01 t/ha)
    yield_t = ears * 38.0 * tkw / 1000.0 * 0.01
    ripeness = float(np.clip((tt - tt_from_bbch(75)) / (tt_from_bbch(89) - tt_from_bbch(75)), 0, 1))

    return CropState(
        thermal_time=tt,
        bbch=bbch,
        plant_density=plant_density,
        shoot_density=float(shoots),
        ear_density=float(ear_density),
        lai=float(lai),
        green_lai=float(green_lai),
        height=float(height),
        chlorophyll=float(cab),
        dry_matter=float(dm),
        n_concentration=float(n_conc),
        n_content=float(n_content),
        nni=float(nni),
        lesion_cover=float(lesion),
        senescence=senescence,
        water_stress=float(water_stress),
        yield_t_ha=float(yield_t),
        ear_ripeness=ripeness,
        n_available=float(n_avail),
    )


#: Relative standard deviation of destructive sampling, per reference variable.
SAMPLING_CV = {
    "lai": 0.10,
    "dry_matter": 0.08,
    "n_concentration": 0.04,
    "n_content": 0.09,
    "nni": 0.06,
    "ear_density": 0.08,
    "yield": 0.04,
}


def reference_rows(
    state: CropState,
    rng: np.random.Generator,
    final_yield: float,
    sampled: bool = False,
) -> list[tuple]:
    """(variable, value, unit) rows of references.csv with destructive-sampling noise.

    Every value is the model's times ``1 + N(0, CV)`` (:data:`SAMPLING_CV`), floored at 0.

    Parameters
    ----------
    state
        Crop state of the plot at the sampling date.
    rng
        Generator of the sampling noise.
    final_yield
        The plot's yield at maturity (t/ha).
    sampled
        False (the default): every variable draws its own noise and the final yield is
        repeated at every date. True: as a laboratory derives them from one sample (the
        thesis of S. Dandrifosse, *Dynamics of wheat organs by close-range multimodal
        machine vision*, Ch. III §3.1): dry matter and %N are drawn, N content = %N x DM
        x 10 kgN/ha and NNI = %N / %Nc(DM) follow from them (CV ≈ 8.9 % and 5.3 %, the
        :data:`SAMPLING_CV` values, but correlated with their inputs), and no yield row
        (:func:`yield_reference` gives it once, at harvest).
    """

    def noisy(key: str, value: float) -> float:
        return float(max(0.0, value * (1 + rng.normal(0, SAMPLING_CV[key]))))

    if sampled:
        lai = noisy("lai", state.lai)
        dm = noisy("dry_matter", state.dry_matter)
        n_conc = noisy("n_concentration", state.n_concentration)
        rows = [
            ("LAI", lai, "m2/m2"),
            ("dry_matter", dm, "t/ha"),
            ("n_concentration", n_conc, "%"),
            ("n_content", n_conc * dm * 10.0, "kgN/ha"),
            ("NNI", n_conc / critical_n_concentration(dm), "1"),
        ]
        if state.ear_density > 0:
            rows.append(("ear_density", noisy("ear_density", state.ear_density), "ears/m2"))
        return rows
    rows = [
        ("LAI", noisy("lai", state.lai), "m2/m2"),
        ("dry_matter", noisy("dry_matter", state.dry_matter), "t/ha"),
        ("n_concentration", noisy("n_concentration", state.n_concentration), "%"),
        ("n_content", noisy("n_content", state.n_content), "kgN/ha"),
        ("NNI", noisy("nni", state.nni), "1"),
    ]
    if state.ear_density > 0:
        rows.append(("ear_density", noisy("ear_density", state.ear_density), "ears/m2"))
    rows.append(("yield", noisy("yield", final_yield), "t/ha"))
    return rows


def yield_reference(final_yield: float, rng: np.random.Generator) -> tuple:
    """(variable, value, unit) of the plot's harvested grain yield (t/ha), CV 4 %."""
    value = float(max(0.0, final_yield * (1 + rng.normal(0, SAMPLING_CV["yield"]))))
    return ("yield", value, "t/ha")
