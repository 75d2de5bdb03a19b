"""The Capture model: sensors, lazy images, exposures, ILS, sun position."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.capture import load_campaign
from phenofuse.config import CampaignConfig
from phenofuse.examples import tiny_campaign
from phenofuse.io.images import InputError


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    path = tiny_campaign(tmp_path_factory.mktemp("cap") / "c", n_captures=3)
    return load_campaign(CampaignConfig.load(path))


def test_capture_knows_its_sensors_and_loads_lazily(campaign):
    cap = campaign.captures[0]
    assert cap.sensors == {"ms800", "rgb_left", "rgb_right"}
    assert cap.has("ms800", "rgb_left") and not cap.has("thermal")
    assert cap._loaded == {}
    nir = cap.image("ms800")
    assert nir.dtype == np.uint16 and nir.shape == (128, 160)  # native 10-bit in uint16
    assert nir.max() <= 1023
    assert cap.image("rgb_left").shape == (128, 160, 3)
    assert cap.image("ms800") is nir  # read once
    with pytest.raises(InputError) as exc:
        cap.image("thermal")
    assert exc.value.reason == "absent:thermal"
    assert cap.exposure("ms800") == pytest.approx(0.0088)
    ils = cap.ils()
    assert ils.range_nm == (350, 1000) and ils.values.shape == ils.wavelength_nm.shape


def test_sun_position_at_the_site(campaign):
    # Gembloux (50.55 N, 4.75 E), 4 May 2021, 11:20 UTC. By hand: declination +15.9°, solar
    # time 11:42 (longitude +19 min, equation of time +3 min), hour angle -4.5°, so
    # cos z = sin 50.55 sin 15.9 + cos 50.55 cos 15.9 cos 4.5 = 0.821: z = 34.8°, sun a little
    # east of south.
    sun = campaign.captures[0].sun
    assert sun.zenith_deg == pytest.approx(34.8, abs=0.5)
    assert sun.elevation_deg == pytest.approx(90 - sun.zenith_deg)
    assert 160 < sun.azimuth_deg < 180


def test_capture_pickles_without_pixels(campaign):
    import pickle

    cap = campaign.captures[1]
    cap.image("ms800")
    clone = pickle.loads(pickle.dumps(cap))
    assert clone._loaded == {} and clone.capture_id == cap.capture_id
    assert clone.image("ms800").shape == (128, 160)
