"""Spectra: the incident-light spectrometer (ILS) record, filter curves and panel spectra.

One convention is used everywhere in phenofuse (ILS readings, panel reflectance, the response
coefficients of ``rig.toml``):

* **Band irradiance** ``E_band = ∫ E(λ) T(λ) dλ`` in W m-2, where ``E(λ)`` is the spectral
  irradiance (W m-2 nm-1) and ``T(λ)`` the filter transmittance normalised to a peak of 1.
  The default filter is the ideal rectangular one (``T = 1`` on
  ``[band − width/2, band + width/2]``, 0 elsewhere), so by default
  ``E_band = ∫ E(λ) dλ`` over that window.
* **Band reflectance** (panel targets) ``ρ_band = ∫ ρ(λ) T(λ) dλ / ∫ T(λ) dλ`` (the mean of
  the spectrum over the same window, "integrated the same way", thesis Ch. VII §4.2.2).
* The response curves are then ``DN = Σ c_k Hlens^k`` with ``Hlens = ρ_band · E_band · t / π``
  (J m-2, thesis Eq. 15).

Integrals use the piecewise-linear interpolant of the samples (exact trapezoids on the union
of the sample grids and the window ends).  Reading files is the only I/O here; everything else
is pure.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "Spectrum",
    "SpectrumError",
    "band_integral",
    "band_mean",
    "read_filter_curve",
    "read_ils_spectrum",
    "read_spectrum_csv",
]

ILS_COLUMNS = ("wavelength_nm", "irradiance_w_m2_nm")
FILTER_COLUMNS = ("wavelength_nm", "transmittance")


class SpectrumError(ValueError):
    """A spectrum file or array that cannot be used (names the file and row when known)."""


@dataclass(frozen=True)
class Spectrum:
    """A sampled spectrum.

    Attributes
    ----------
    wavelength_nm : numpy.ndarray
        Strictly increasing wavelengths (nm), float64, shape (N,), N >= 2.
    values : numpy.ndarray
        Samples at those wavelengths, float64, shape (N,): spectral irradiance
        (W m-2 nm-1), transmittance (0-1) or reflectance (0-1).
    """

    wavelength_nm: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        wl = np.asarray(self.wavelength_nm, dtype=np.float64).ravel()
        v = np.asarray(self.values, dtype=np.float64).ravel()
        if wl.size != v.size or wl.size < 2:
            raise SpectrumError(
                f"a spectrum needs >= 2 (wavelength, value) pairs of equal length, "
                f"got {wl.size} wavelengths and {v.size} values"
            )
        if not (np.all(np.isfinite(wl)) and np.all(np.isfinite(v))):
            raise SpectrumError("a spectrum must hold finite numbers only")
        if np.any(np.diff(wl) <= 0):
            raise SpectrumError("spectrum wavelengths must be strictly increasing")
        object.__setattr__(self, "wavelength_nm", wl)
        object.__setattr__(self, "values", v)

    @property
    def range_nm(self) -> tuple[float, float]:
        """(first, last) wavelength in nm."""
        return float(self.wavelength_nm[0]), float(self.wavelength_nm[-1])

    def integrate(self, low_nm: float | None = None, high_nm: float | None = None) -> float:
        """∫ values dλ over ``[low_nm, high_nm]`` (default: the whole spectrum).

        Parameters
        ----------
        low_nm, high_nm
            Integration window in nm; must lie inside the spectrum's range.

        Returns
        -------
        float
            The integral, in the unit of ``values`` × nm (W m-2 for an ILS record).
        """
        lo, hi = self.range_nm
        low = lo if low_nm is None else float(low_nm)
        high = hi if high_nm is None else float(high_nm)
        _check_window(self, low, high)
        grid = _window_grid(self.wavelength_nm, low, high)
        return float(np.trapezoid(np.interp(grid, self.wavelength_nm, self.values), grid))


def band_integral(
    spectrum: Spectrum,
    band_nm: float,
    bandwidth_nm: float,
    filter_curve: Spectrum | None = None,
) -> float:
    """Band integral ``∫ S(λ) T(λ) dλ`` (the phenofuse band-irradiance convention).

    Parameters
    ----------
    spectrum
        Spectral irradiance (W m-2 nm-1), or any spectrum.
    band_nm, bandwidth_nm
        Centre and full width of the ideal rectangular filter (nm), used when no
        ``filter_curve`` is given.
    filter_curve
        Measured transmittance; normalised here to a peak of 1 and integrated over its own
        support (which must lie inside the spectrum's range).

    Returns
    -------
    float
        The band integral (W m-2 for an irradiance spectrum).
    """
    if filter_curve is None:
        if bandwidth_nm <= 0:
            raise SpectrumError(f"bandwidth must be > 0 nm, got {bandwidth_nm}")
        return spectrum.integrate(band_nm - bandwidth_nm / 2.0, band_nm + bandwidth_nm / 2.0)
    wl, product = _filter_product(spectrum, filter_curve)
    return float(np.trapezoid(product, wl))


def band_mean(
    spectrum: Spectrum,
    band_nm: float,
    bandwidth_nm: float,
    filter_curve: Spectrum | None = None,
) -> float:
    """Filter-weighted mean ``∫ S T dλ / ∫ T dλ`` (band reflectance of a panel target).

    Parameters
    ----------
    spectrum
        Reflectance spectrum (0-1), or any spectrum.
    band_nm, bandwidth_nm, filter_curve
        As in :func:`band_integral`.

    Returns
    -------
    float
        The band-averaged value, in the unit of ``spectrum.values``.
    """
    if filter_curve is None:
        return band_integral(spectrum, band_nm, bandwidth_nm) / bandwidth_nm
    wl, product = _filter_product(spectrum, filter_curve)
    t = _normalised(filter_curve)
    weight = np.trapezoid(np.interp(wl, t.wavelength_nm, t.values), wl)
    if weight <= 0:
        raise SpectrumError("the filter curve transmits nothing")
    return float(np.trapezoid(product, wl) / weight)


def read_spectrum_csv(path: str | Path, columns: tuple[str, str]) -> Spectrum:
    """Read a two-column spectrum CSV with a header row.

    Parameters
    ----------
    path
        CSV file; the header must name ``columns`` (other columns are ignored).
    columns
        (wavelength column, value column).

    Returns
    -------
    Spectrum

    Raises
    ------
    SpectrumError
        Naming the file, and the row when a value is bad; also for a file that is not
        UTF-8 text or not CSV.
    """
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in columns if c not in header]
            if missing:
                raise SpectrumError(
                    f"{path}: missing column(s) {', '.join(missing)} "
                    f"(expected header {','.join(columns)}, got {','.join(header) or 'none'})"
                )
            wl: list[float] = []
            values: list[float] = []
            for row_number, row in enumerate(reader, start=2):
                row = {k.strip(): v for k, v in row.items() if k is not None}
                try:
                    wl.append(float(row[columns[0]]))
                    values.append(float(row[columns[1]]))
                except (TypeError, ValueError) as exc:
                    raise SpectrumError(
                        f"{path}, row {row_number}: expected numbers in {columns[0]} and "
                        f"{columns[1]}, got {row.get(columns[0])!r}, {row.get(columns[1])!r}"
                    ) from exc
    except OSError as exc:
        raise SpectrumError(f"{path}: cannot read spectrum ({exc})") from exc
    except (UnicodeDecodeError, csv.Error) as exc:
        raise SpectrumError(
            f"{path}: not a UTF-8 CSV file ({exc}); write it as CSV {columns[0]},{columns[1]}"
        ) from exc
    try:
        return Spectrum(np.array(wl), np.array(values))
    except SpectrumError as exc:
        raise SpectrumError(f"{path}: {exc}") from exc


def read_ils_spectrum(path: str | Path) -> Spectrum:
    """Read an ILS record: CSV ``wavelength_nm,irradiance_w_m2_nm`` (W m-2 nm-1).

    Negative irradiance samples (dark-current noise of the spectrometer) are kept as read.
    """
    return read_spectrum_csv(path, ILS_COLUMNS)


def read_filter_curve(path: str | Path, base_dir: str | Path | None = None) -> Spectrum:
    """Read a measured filter curve: CSV ``wavelength_nm,transmittance`` (0-1 or %).

    Parameters
    ----------
    path
        The CSV file; a relative path is taken relative to ``base_dir``.
    base_dir
        Folder of relative paths: for a camera's ``filter_curve``, the folder of ``rig.toml``
        (None = the current directory).

    Raises
    ------
    SpectrumError
        Missing or unreadable file (names the file).
    """
    p = Path(path).expanduser()
    if base_dir is not None and not p.is_absolute():
        p = Path(base_dir) / p
    return read_spectrum_csv(p, FILTER_COLUMNS)


# --------------------------------------------------------------------------------------


def _check_window(spectrum: Spectrum, low: float, high: float) -> None:
    lo, hi = spectrum.range_nm
    if not high > low:
        raise SpectrumError(f"empty integration window [{low}, {high}] nm")
    # A tolerance of 1e-9 nm accepts windows that end exactly on the last sample.
    if low < lo - 1e-9 or high > hi + 1e-9:
        raise SpectrumError(
            f"the spectrum ({lo:g}-{hi:g} nm) does not cover the band [{low:g}, {high:g}] nm"
        )


def _window_grid(wl: np.ndarray, low: float, high: float) -> np.ndarray:
    inside = wl[(wl > low) & (wl < high)]
    return np.concatenate([[low], inside, [high]])


def _normalised(filter_curve: Spectrum) -> Spectrum:
    peak = float(filter_curve.values.max())
    if peak <= 0:
        raise SpectrumError("the filter curve transmits nothing")
    return Spectrum(filter_curve.wavelength_nm, np.clip(filter_curve.values, 0, None) / peak)


def _filter_product(spectrum: Spectrum, filter_curve: Spectrum) -> tuple[np.ndarray, np.ndarray]:
    t = _normalised(filter_curve)
    low, high = t.range_nm
    _check_window(spectrum, low, high)
    grid = np.union1d(
        _window_grid(spectrum.wavelength_nm, low, high), _window_grid(t.wavelength_nm, low, high)
    )
    product = np.interp(grid, spectrum.wavelength_nm, spectrum.values) * np.interp(
        grid, t.wavelength_nm, t.values
    )
    return grid, product
