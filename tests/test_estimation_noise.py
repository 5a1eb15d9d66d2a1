"""Noise levels of the smoother: spectral floor, sanity bound, reporting (issue 3)."""

from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from forcestate.errors import InputError
from forcestate.estimation import estimate_states
from forcestate.estimation.smoother_noise import (
    NO_BAND_METHOD,
    noise_floor,
    noise_level,
    spectral_noise_floor,
)
from forcestate.excitation import modulated_sine
from forcestate.pipeline import identify
from forcestate.recording import Recording
from forcestate.simulate import measure, simulate
from references import best_linear_approximation

SAMPLE_RATE = 1000.0
SILVERBOX = Path("/work/shared/data/silverbox/SNLS80mV.mat")


def _band_limited(n_samples, band, seed):
    """Unit-RMS random signal band-limited to ``band`` [Hz] (8th-order Butterworth)."""
    rng = np.random.default_rng(seed)
    sos = signal.butter(8, band, fs=SAMPLE_RATE, output="sos")
    values = signal.sosfiltfilt(sos, rng.standard_normal(n_samples + 2000))[1000:-1000]
    return values / np.sqrt(np.mean(values**2))


def test_spectral_floor_reads_white_noise_above_a_wide_band():
    # content up to 0.6 of Nyquist: the fourth difference sees the signal, the spectrum does not
    n_samples, sigma = 40000, 1e-3
    clean = _band_limited(n_samples, 300.0, seed=1)
    noisy = clean + sigma * np.random.default_rng(2).standard_normal(n_samples)
    spectral = spectral_noise_floor(noisy, SAMPLE_RATE, band_frequency=330.0)
    np.testing.assert_allclose(spectral, sigma, rtol=0.05, atol=0, err_msg="spectral floor")
    assert noise_floor(noisy) > 10 * sigma, "the 4th difference should be signal-dominated"
    level, method = noise_level(noisy, SAMPLE_RATE, band_frequency=330.0)
    assert method == "spectrum"
    np.testing.assert_allclose(level, spectral, rtol=1e-12, atol=0, err_msg="noise_level")


def test_fourth_difference_bounds_the_spectrum_and_takes_over_at_nyquist():
    n_samples, sigma = 20000, 1e-2
    rng = np.random.default_rng(3)
    time = np.arange(n_samples) / SAMPLE_RATE
    noisy = np.sin(2 * np.pi * 7.0 * time) + sigma * rng.standard_normal(n_samples)
    difference = noise_floor(noisy)
    np.testing.assert_allclose(difference, sigma, rtol=0.05, atol=0, err_msg="4th difference")
    assert spectral_noise_floor(noisy, SAMPLE_RATE, band_frequency=499.9) is None
    level, method = noise_level(noisy, SAMPLE_RATE, band_frequency=499.9)
    assert (level, method) == (difference, NO_BAND_METHOD)
    level, _ = noise_level(noisy, SAMPLE_RATE)
    assert level <= difference


def _displacement_recording(noise=None):
    mass, truth = 1.0, {"k1": 1e4, "b1": 2.0, "k3": 1e10}
    f0 = np.sqrt(truth["k1"] / mass) / (2 * np.pi)
    excitation = modulated_sine(f0 / 6, 10.0, 20, 100 * f0 / 6)
    simulation = simulate(truth, mass, excitation.force, excitation.sample_rate)
    return measure(
        simulation, roles=("force", "displacement"), noise=noise, rng=np.random.default_rng(4)
    )


def test_noise_levels_are_reported_in_the_states():
    recording = _displacement_recording(noise={"displacement": 0.01})
    states = estimate_states(recording, "smoother")
    ((name, value),) = states.noise_levels
    assert name == "displacement"
    expected = 0.01 * np.sqrt(np.mean(np.square(recording.displacement)))
    np.testing.assert_allclose(value, expected, rtol=0.1, atol=0, err_msg="noise std")
    report = states.to_dict()["noise"]["displacement"]
    assert report["unit"] == "m"
    assert report["method"] in ("spectrum", "fourth difference", NO_BAND_METHOD)
    assert states.to_dict()["jerk_intensity"]["value"] == states.jerk_intensity > 0
    given = estimate_states(recording, "smoother", noise_std={"displacement": 2e-6})
    assert given.noise_levels == (("displacement", 2e-6),)
    assert given.to_dict()["noise"]["displacement"]["method"] == "given"


@pytest.mark.parametrize("option", ["test_frequency", "gains", "augmented", "cutoff"])
def test_unknown_smoother_options_raise(option):
    recording = _displacement_recording()
    with pytest.raises(InputError, match=option):
        estimate_states(recording, "smoother", **{option: 1.0})


@pytest.mark.skipif(not SILVERBOX.is_file(), reason=f"Silverbox data not found at {SILVERBOX}")
def test_silverbox_displacement_only_gives_a_positive_mass_and_cubic_stiffness():
    from scipy.io import loadmat

    data = loadmat(SILVERBOX)
    estimation = slice(40650, 127400)
    recording = Recording.from_arrays(
        sample_rate=1e7 / 2**14,
        force=data["V1"].ravel()[estimation],
        displacement=data["V2"].ravel()[estimation],
    )
    result = identify(recording, fit_mass=True, terms="k1,b1,k3", estimator="smoother")
    ((_, level),) = result.states.noise_levels
    assert level < 1e-3, f"noise floor {level:.3g} V: signal read as noise"
    # against scipy's best linear approximation (H1 = Pxy / Pxx, tests/references.py):
    # the mass is its w^2 term (3 % for Welch's bias); its stiffness is the statistical
    # linearisation k1 + 3 k3 E[x^2] of the cubic (exact for a Gaussian displacement, which
    # a random-phase multisine nearly is: 3 %)
    bla_k1, bla_mass = best_linear_approximation(
        recording.force, recording.displacement, recording.sample_rate
    )
    np.testing.assert_allclose(
        result.model.mass.value, bla_mass, rtol=0.03, atol=0, err_msg=result.summary()
    )
    assert result.parameters["k3"].value > 0, result.summary()  # a hardening spring
    x = recording.displacement - recording.displacement.mean()
    linearised = result.parameters["k1"].value + 3 * result.parameters["k3"].value * np.mean(x**2)
    np.testing.assert_allclose(linearised, bla_k1, rtol=0.03, atol=0, err_msg=result.summary())


def test_noise_floor_of_a_long_record_reads_bounded_blocks_and_finds_the_noise():
    """Over 2^18 samples the floor reads 16 evenly spaced blocks of 2^14; it still finds
    sigma (the MAD of 2^18 fourth differences has a relative spread of about 0.4 %), the
    blocks' value is the MAD of their own fourth differences (numpy's median, written out
    here), and a record of 2^18 samples or fewer is read whole."""
    rng = np.random.default_rng(3)
    sigma = 0.3
    n = 3_000_000
    slow = 5.0 * np.sin(2 * np.pi * 2.0 * np.arange(n) / SAMPLE_RATE)  # 2 Hz: no 4th diff
    values = slow + sigma * rng.standard_normal(n)
    np.testing.assert_allclose(
        noise_floor(values), sigma, rtol=0.02, err_msg="noise std from the bounded blocks [-]"
    )

    def mad_sigma(pieces):
        d4 = np.concatenate([np.diff(piece, 4) for piece in pieces])
        return 1.482602218505602 * np.median(np.abs(d4 - np.median(d4))) / np.sqrt(70.0)

    starts = np.linspace(0, n - (1 << 14), 16).astype(np.int64)
    np.testing.assert_allclose(
        noise_floor(values),
        mad_sigma([values[s : s + (1 << 14)] for s in starts]),
        rtol=1e-12,
        err_msg="a long record: the MAD over 16 blocks of 2^14 samples",
    )
    short = values[: 1 << 18]
    np.testing.assert_allclose(
        noise_floor(short), mad_sigma([short]), rtol=1e-12, err_msg="2^18 samples read whole"
    )


def test_dominant_frequency_of_a_long_record_reads_its_middle():
    from forcestate.fit.separable import dominant_frequency

    n = 3_000_000
    x = np.sin(2 * np.pi * 12.5 * np.arange(n) / SAMPLE_RATE)
    np.testing.assert_allclose(
        dominant_frequency(x, SAMPLE_RATE),
        12.5,
        atol=SAMPLE_RATE / 2**20,
        err_msg="peak frequency [Hz] within the resolution of the middle 2^20 samples",
    )


def test_power_frequencies_of_a_long_record_come_from_32_blocks():
    """Over 2^21 samples the force's power spectrum is summed over 32 blocks of 2^16: the
    frequencies below which 1 % and 99.9 % of the power lie stay those of the whole record
    to within a few bins of fs / 2^16."""
    from forcestate.signals import POWER_SAMPLES, power_frequencies

    rng = np.random.default_rng(8)
    n = 3 * POWER_SAMPLES // 2
    t = np.arange(n) / SAMPLE_RATE
    force = np.sin(2 * np.pi * 10.0 * t) + 0.2 * np.sin(2 * np.pi * 47.0 * t)
    force += 0.01 * rng.standard_normal(n)
    spectrum = np.abs(np.fft.rfft(force - force.mean())) ** 2  # the whole record's
    freqs = np.fft.rfftfreq(n, 1.0 / SAMPLE_RATE)
    cumulative = np.cumsum(spectrum) / spectrum.sum()
    exact = [freqs[np.searchsorted(cumulative, f)] for f in (0.01, 0.999)]
    np.testing.assert_allclose(
        power_frequencies(force, SAMPLE_RATE, (0.01, 0.999)),
        exact,
        atol=4 * SAMPLE_RATE / 2**16,
        err_msg="power fractions' frequencies [Hz]",
    )


@pytest.mark.parametrize("scale", [1.0, 1e-9, 0.0])
def test_noise_floor_bound_equals_the_rms_formula(scale):
    """The floor's shortcut (RMS formed only when it can bind) gives max(estimate,
    1e-12 RMS, 1e-300) for estimates above, at and below the floor."""
    from forcestate.estimation.smoother_noise import _floored

    values = scale * np.random.default_rng(3).standard_normal((1, 4096))
    rms_floor = 1e-12 * float(np.sqrt(np.mean(np.square(values)))) or 1e-300
    for estimate in (0.0, 1e-300, 0.5 * rms_floor, rms_floor, 2.0 * rms_floor, 1e-3):
        np.testing.assert_allclose(
            _floored(estimate, values),
            max(estimate, rms_floor),
            rtol=0,
            atol=0,
            err_msg=f"floored noise level of {estimate} at signal scale {scale}",
        )
