"""The kidnap detector alone: consistent offsets are kidnaps, unrelated outliers are not, dof by dimension."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from relocalize.backend.kidnap import FrameModes, KidnapConfig, KidnapDeclaration, KidnapDetector
from relocalize.errors import ConfigError
from relocalize.geometry import between, compose, inverse
from tests.backend.chains import Chain, make_chain

STEP = np.array([1.0, 0.0, 0.05])  # 1 m forward, a gentle left turn, per frame
ODO_COV = np.diag([0.02**2, 0.01**2, 0.002**2])
MEAS_COV = np.diag([1.0, 1.0, 0.05**2])
BIG_NIS = 1e4  # far beyond any quantile: every measurement disagrees with the prediction


def truth_chain(n: int) -> np.ndarray:
    poses = np.zeros((n, 3))
    for k in range(1, n):
        poses[k] = compose(poses[k - 1], STEP)
    return poses


def feed(detector: KidnapDetector, measurements: np.ndarray, nis: float = BIG_NIS, dim: int = 3) -> list[int]:
    """Feed every frame (exact odometry); the frames at which a kidnap is declared."""
    out = []
    for k, m in enumerate(measurements):
        d = None if k == 0 else STEP
        c = None if k == 0 else ODO_COV
        cov = MEAS_COV.copy()
        if not np.isfinite(m[2]):
            cov[2, :] = cov[:, 2] = np.nan
        found = detector.observe(k, d, c, m, cov, nis, dim)
        if found is not None:
            out.append(found.frame)
    return out


def test_consistent_offset_is_a_kidnap() -> None:
    rng = np.random.default_rng(1)
    truth = truth_chain(12)
    carried = compose(np.array([60.0, -40.0, 1.2]), truth)  # the same motion, somewhere else
    meas = carried + rng.normal(0.0, [0.5, 0.5, 0.02], carried.shape)
    detector = KidnapDetector(KidnapConfig(window=5))
    found = []
    for k in range(len(meas)):
        d = detector.observe(
            k, None if k == 0 else STEP, None if k == 0 else ODO_COV, meas[k], MEAS_COV, BIG_NIS, 3
        )
        if d is not None:
            found.append(d)
    # Declared at the 5th; the same hypothesis again (frames 5-9, still rejected) explains measurements
    # the track rejected before, the look-alike signature: refused, not declared twice.
    assert [d.frame for d in found] == [4]
    assert detector.look_alike_refusals == 1
    first = found[0]
    assert first.run_frames == (0, 1, 2, 3, 4)
    assert first.dof == 5 * 3 - 3
    err = between(carried[4], first.pose)
    assert np.hypot(err[0], err[1]) < 1.5 and abs(err[2]) < 0.05
    # The stated covariance covers the error (NEES well inside a generous χ²₃ bound).
    e = first.pose - carried[4]
    assert e @ np.linalg.solve(first.covariance, e) < chi2.ppf(0.999, 3)


def test_burst_of_unrelated_outliers_is_not_a_kidnap() -> None:
    rng = np.random.default_rng(2)
    truth = truth_chain(40)
    r = 35.0 * np.sqrt(rng.random(40))
    a = rng.uniform(-np.pi, np.pi, 40)
    meas = truth + np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-1.5, 1.5, 40)])
    assert feed(KidnapDetector(KidnapConfig(window=5)), meas) == []


def test_agreeing_measurement_ends_the_run() -> None:
    truth = truth_chain(12)
    carried = compose(np.array([60.0, -40.0, 1.2]), truth)
    detector = KidnapDetector(KidnapConfig(window=5))
    declared = []
    for k in range(12):
        # Every fourth measurement agrees with the prediction: no run ever reaches 5.
        nis = 1.0 if k % 4 == 3 else BIG_NIS
        d = detector.observe(
            k, None if k == 0 else STEP, None if k == 0 else ODO_COV, carried[k], MEAS_COV, nis, 3
        )
        declared.append(d)
    assert all(d is None for d in declared)


def test_position_only_uses_two_degrees_of_freedom() -> None:
    # A NIS between the χ²₂ and χ²₃ quantiles disagrees as a 2-D measurement, not as a 3-D one.
    p = KidnapConfig().disagree_probability
    nis = 0.5 * (chi2.ppf(p, 2) + chi2.ppf(p, 3))
    truth = truth_chain(12)
    carried = compose(np.array([60.0, -40.0, 1.2]), truth)
    full = feed(KidnapDetector(KidnapConfig(window=5)), carried, nis=nis, dim=3)
    assert full == []
    position_only = carried.copy()
    position_only[:, 2] = np.nan
    detector = KidnapDetector(KidnapConfig(window=5, min_travel_m=5.0))
    found = []
    for k in range(12):
        cov = MEAS_COV.copy()
        cov[2, :] = cov[:, 2] = np.nan
        d = detector.observe(
            k, None if k == 0 else STEP, None if k == 0 else ODO_COV, position_only[k], cov, nis, 2
        )
        if d is not None:
            found.append(d)
    # The heading of a position-only run needs motion: declared at the first frame 5 m (straight line)
    # from the run's start; the fit's dof is 2 per measurement − 3.
    travelled = np.linalg.norm(truth[:, :2] - truth[0, :2], axis=1)
    assert found and found[0].frame == int(np.flatnonzero(travelled >= 5.0)[0])
    assert found[0].dof == 2 * len(found[0].run_frames) - 3
    # Noise-free measurements: the declared pose is the carried pose at the declaration frame.
    at = carried[found[0].frame]
    assert np.allclose(found[0].pose[:2], at[:2], atol=1e-6)
    assert abs(float(np.angle(np.exp(1j * (found[0].pose[2] - at[2]))))) < 1e-6


def test_config_is_checked() -> None:
    with pytest.raises(ConfigError, match="window"):
        KidnapDetector(KidnapConfig(window=1))
    with pytest.raises(ConfigError, match="consistency_probability"):
        KidnapDetector(KidnapConfig(consistency_probability=1.0))


def test_look_alike_burst_is_declared_then_retracted_and_the_track_restored() -> None:
    """A 7-frame burst of measurements of a rigidly shifted twin place (a look-alike) is declared after 5
    frames, then retracted when the true place's measurements return: no kidnap remains, the abandoned
    track is restored with its odometry link, and the whole-session smoothing follows the truth."""
    from relocalize.backend.smoother import Backend, InitialPrior
    from relocalize.backend.strategies import BackendConfig, resolve_backend

    rng = np.random.default_rng(5)
    n = 60
    truth = truth_chain(n)
    meas = truth + rng.normal(0.0, [0.5, 0.5, 0.02], truth.shape)
    burst = range(20, 27)
    for k in burst:
        meas[k] = compose(np.array([80.0, 0.0, 0.0]), truth[k]) + rng.normal(0.0, [0.5, 0.5, 0.02])
    backend = Backend(
        resolve_backend("detect", BackendConfig()), InitialPrior(truth[0], np.diag([1.0, 1.0, 0.01]))
    )
    for k in range(n):
        backend.add_frame(
            1_000_000 * (k + 1), None if k == 0 else STEP, None if k == 0 else ODO_COV, meas[k], MEAS_COV
        )
    result = backend.result(backend.smooth())
    assert result.counts["kidnaps_retracted"] == 1
    assert result.counts["kidnaps_declared"] == 0
    assert "kidnap" not in result.status
    assert result.status[24] == "rejected"  # the retracted declaration's frame
    # During the burst the online estimate followed the twin (it was causal); after, the true track.
    assert np.linalg.norm(result.online_pose[25, :2] - truth[25, :2]) > 40.0
    assert np.max(np.linalg.norm(result.online_pose[30:, :2] - truth[30:, :2], axis=1)) < 2.0
    assert np.max(np.linalg.norm(result.smoothed_pose[:, :2] - truth[:, :2], axis=1)) < 2.0


def test_a_restore_that_gtsam_cannot_solve_reverts_by_a_new_declaration(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """When the restored track's system is ill-posed (GTSAM raises), the replay goes on: the back end
    returns to the abandoned track by a second declaration instead of a retraction, and says so."""
    from relocalize.backend.recovery import AbandonedTrack
    from relocalize.backend.smoother import Backend, InitialPrior
    from relocalize.backend.strategies import BackendConfig, resolve_backend

    def fail(*_args: object, **_kwargs: object) -> None:
        raise RuntimeError("Indeterminate linear system detected while working near variable x1")

    monkeypatch.setattr(AbandonedTrack, "restore", fail)
    rng = np.random.default_rng(5)
    n = 60
    truth = truth_chain(n)
    meas = truth + rng.normal(0.0, [0.5, 0.5, 0.02], truth.shape)
    for k in range(20, 27):
        meas[k] = compose(np.array([80.0, 0.0, 0.0]), truth[k]) + rng.normal(0.0, [0.5, 0.5, 0.02])
    backend = Backend(
        resolve_backend("detect", BackendConfig()), InitialPrior(truth[0], np.diag([1.0, 1.0, 0.01]))
    )
    with caplog.at_level("WARNING", logger="relocalize.backend.smoother"):
        for k in range(n):
            backend.add_frame(
                1_000_000 * (k + 1), None if k == 0 else STEP, None if k == 0 else ODO_COV, meas[k], MEAS_COV
            )
    result = backend.result(backend.smooth())
    assert result.counts["kidnaps_retracted"] == 0
    assert result.counts["kidnaps_declared"] == 2  # the burst, then the way back
    assert any("reverting to it by a new declaration" in r.message for r in caplog.records)
    assert np.max(np.linalg.norm(result.online_pose[40:, :2] - truth[40:, :2], axis=1)) < 3.0


def test_probation_is_checked() -> None:
    with pytest.raises(ConfigError, match="probation"):
        KidnapDetector(KidnapConfig(probation=0))


def test_ambiguous_window_is_checked() -> None:
    with pytest.raises(ConfigError, match="ambiguous_window"):
        KidnapDetector(KidnapConfig(ambiguous_window=3))


# ---------------------------------------------------------------------------------------------- modes

HZ_US = 200_000  # 5 Hz
TRACK_COV = np.diag([0.3**2, 0.3**2, 0.01**2])  # the track's predicted covariance, world axes
WRONG_COV = np.diag([2.0**2, 2.0**2, 0.05**2])  # a confident look-alike place, σ 2 m
LOOK_ALIKE = np.array([70.0, -45.0, 0.4])  # world_T_world of the run: 40–120 m from the truth


def slow_chain(n: int, seed: int) -> Chain:
    """A turning drive at about 1.2 m/s, 5 Hz, realistic odometry (tests/backend/chains.py)."""
    c = make_chain(n, seed, odometry_sigmas=(0.01, 0.005, 0.001))
    return c


#: A probation longer than a 40 s look-alike run of single-Gaussian measurements, with the abandoned
#: track's covariance carried along the odometry: what containing such a run takes (not the default).
CONTAINING = KidnapConfig(probation=250, history=250, carry_abandoned_covariance=True)


def run_detector(
    chain: Chain,
    measured: list[list[tuple[np.ndarray, np.ndarray, float]] | None],
    *,
    track: np.ndarray | None = None,
    config: KidnapConfig | None = None,
) -> tuple[KidnapDetector, list[KidnapDeclaration]]:
    """Feed a chain's frames with the given measurements — per frame None (single Gaussian: the chain's),
    or modes [(pose, covariance, weight), …] — against a track that follows ``track`` (default the
    truth) and, as the back end does, jumps to each declaration's pose (then moves with the truth);
    every declaration, provisional ones included."""
    detector = KidnapDetector(config or KidnapConfig())
    track = (chain.truth if track is None else track).copy()
    out = []
    for k in range(len(chain.truth)):
        d = None if k == 0 else chain.delta[k]
        dc = None if k == 0 else chain.delta_covariance[k]
        modes = None
        m, r = chain.measurement[k], chain.measurement_covariance[k]
        if measured[k] is not None:
            spec = measured[k]
            assert spec is not None
            modes = FrameModes(
                np.array([p for p, _, _ in spec]),
                np.array([c for _, c, _ in spec]),
                np.array([w for *_, w in spec]),
            )
            m, r = modes.pose[0], modes.covariance[0]
        nu = m[:2] - track[k, :2]
        nis = float(nu @ np.linalg.solve(r[:2, :2] + TRACK_COV[:2, :2], nu))  # of the single Gaussian
        found = detector.observe(k, d, dc, m, r, nis, 3, track[k], TRACK_COV, modes=modes)
        if found is not None:
            out.append(found)
            track[k:] = compose(compose(found.pose, inverse(chain.truth[k])), chain.truth[k:])
    return detector, out


def look_alike_modes(
    chain: Chain, frames: range, rng: np.random.Generator, *, true_mode: bool = True
) -> list[list[tuple[np.ndarray, np.ndarray, float]] | None]:
    """Measurements with a look-alike run over ``frames``: mode 0 the look-alike place (moving with the
    robot, σ 2 m, w₀ = 0.95 − w₁), mode 1 the true place (the chain's measurement, w₁ ~ Beta(2, 5));
    without ``true_mode`` the run's frames carry the look-alike place alone."""
    out: list[list[tuple[np.ndarray, np.ndarray, float]] | None] = [None] * len(chain.truth)
    for k in frames:
        wrong = compose(LOOK_ALIKE, chain.truth[k]) + rng.normal(0.0, [2.0, 2.0, 0.05])
        w1 = float(np.clip(rng.beta(2.0, 5.0), 0.01, 0.47))
        out[k] = [(wrong, WRONG_COV, 0.95 - w1)]
        if true_mode:
            out[k] = [*out[k], (chain.measurement[k], chain.measurement_covariance[k], w1)]  # type: ignore[misc]
    return out


def test_look_alike_run_with_the_true_place_as_a_mode_is_not_declared() -> None:
    """40 s of a confident look-alike place moving with the robot: its frames also carry the true place
    as a secondary mode, which agrees with the track — no run, no declaration, provisional or not."""
    chain = slow_chain(400, 11)
    measured = look_alike_modes(chain, range(100, 300), np.random.default_rng(3))
    detector, found = run_detector(chain, measured)
    assert found == []
    assert detector.look_alike_refusals == 0 and not detector.on_probation
    # The same run without the true place's mode is a consistent disagreeing run: declared (and, the
    # run over, retracted: the revert comes back within 5 s of its end).
    single = look_alike_modes(chain, range(100, 300), np.random.default_rng(3), true_mode=False)
    _, found = run_detector(chain, single, config=CONTAINING)
    assert [d.revert for d in found] == [False, True]
    assert 100 < found[0].frame <= 100 + KidnapConfig().window + 2
    assert 299 < found[1].frame <= 299 + 5 * 5


@pytest.mark.parametrize("with_modes", [False, True])
def test_teleport_is_declared_with_modes_or_without(with_modes: bool) -> None:
    """After a real teleport no mode agrees with the track (which goes on at the old place): the new
    place is declared within the window, with modes (the new place first, another look-alike of it
    second) or without."""
    chain = slow_chain(200, 12)
    teleport = 100
    carried = compose(np.array([-80.0, 60.0, 1.1]), chain.truth)  # where the robot really is after it
    twin = compose(np.array([40.0, 90.0, -0.7]), chain.truth)
    rng = np.random.default_rng(4)
    track = chain.truth  # the old place, carried on by odometry
    measured: list[list[tuple[np.ndarray, np.ndarray, float]] | None] = [None] * 200
    for k in range(teleport, 200):
        here = carried[k] + rng.normal(0.0, [1.0, 1.0, 0.03])
        other = twin[k] + rng.normal(0.0, [1.0, 1.0, 0.03])
        measured[k] = (
            [(here, WRONG_COV, 0.7), (other, WRONG_COV, 0.2)] if with_modes else [(here, WRONG_COV, 1.0)]
        )
    _, found = run_detector(chain, measured, track=track)
    assert found and found[0].frame == teleport + KidnapConfig().window - 1 and not found[0].revert
    assert np.linalg.norm(found[0].pose[:2] - carried[found[0].frame, :2]) < 3.0


def test_a_mode_history_that_returns_is_refused() -> None:
    """The look-alike place first shows as a secondary mode (the track keeps the true one), then becomes
    the only place the measurements offer, beside an unrelated one: its run is consistent and disagrees
    with the track, but the mixtures already proposed it — refused, not declared. Without that history
    the same run is declared."""
    chain = slow_chain(160, 13)
    rng = np.random.default_rng(5)
    wrong = compose(LOOK_ALIKE, chain.truth) + rng.normal(0.0, [2.0, 2.0, 0.05], chain.truth.shape)
    far = chain.truth + np.column_stack(
        [rng.uniform(150, 200, 160), rng.uniform(150, 200, 160), np.zeros(160)]
    )
    history: list[list[tuple[np.ndarray, np.ndarray, float]] | None] = [None] * 160
    for k in range(60, 80):  # the true place first, the look-alike place as the second mode
        history[k] = [
            (chain.measurement[k], chain.measurement_covariance[k], 0.6),
            (wrong[k], WRONG_COV, 0.3),
        ]
    run = range(90, 105)  # shorter than ambiguous_window: the refusal holds
    for k in run:
        history[k] = [(wrong[k], WRONG_COV, 0.6), (far[k], WRONG_COV, 0.3)]
    detector, found = run_detector(chain, history)
    assert found == [] and detector.look_alike_refusals == 1
    fresh = [None if k < 90 else history[k] for k in range(160)]
    _, found = run_detector(chain, fresh)
    # Declared at the run's 5th frame; retracted when the true place comes back after it.
    assert [(d.frame, d.revert) for d in found] == [(90 + KidnapConfig().window - 1, False), (105, True)]


def test_modes_are_judged_at_the_gate_quantile_of_their_dimension() -> None:
    """A secondary mode whose NIS lies between χ²₂ and χ²₃ at the gate probability agrees as a full pose
    (no declaration) and disagrees as a position-only mode (the look-alike run is declared)."""
    p = KidnapConfig().mode_agree_probability
    nis = 0.5 * (chi2.ppf(p, 2) + chi2.ppf(p, 3))
    chain = slow_chain(120, 14)
    rng = np.random.default_rng(6)
    for position_only, expected in ((False, 0), (True, 1)):
        measured: list[list[tuple[np.ndarray, np.ndarray, float]] | None] = [None] * 120
        for k in range(40, 70):
            s = MEAS_COV + TRACK_COV
            near = chain.truth[k] + np.array([np.sqrt(nis * s[0, 0]), 0.0, 0.0])
            wrong = compose(LOOK_ALIKE, chain.truth[k]) + rng.normal(0.0, [0.5, 0.5, 0.01])
            near_cov, wrong_cov = MEAS_COV.copy(), WRONG_COV.copy()
            if position_only:
                near[2] = wrong[2] = np.nan
                for c in (near_cov, wrong_cov):
                    c[2, :] = c[:, 2] = np.nan
            measured[k] = [(wrong, wrong_cov, 0.7), (near, near_cov, 0.25)]
        _, found = run_detector(chain, measured, config=KidnapConfig(probation=100, history=100))
        assert len([d for d in found if not d.revert]) == expected, position_only


def test_single_mode_look_alike_run_is_retracted_within_5_s_of_its_end(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """End to end with ``detect``: a 40 s look-alike run of single-Gaussian measurements (causally a
    teleport until it ends) is declared provisionally and retracted within 5 s of the run's end; no
    kidnap remains and the online estimate is back on the true place."""
    from relocalize.backend.smoother import Backend, InitialPrior
    from relocalize.backend.strategies import BackendConfig, resolve_backend

    n, run = 400, range(100, 300)
    chain = slow_chain(n, 15)
    single = look_alike_modes(chain, run, np.random.default_rng(7), true_mode=False)
    backend = Backend(
        resolve_backend("detect", BackendConfig(kidnap=CONTAINING)),
        InitialPrior(chain.truth[0], np.diag([1.0, 1.0, 0.01])),
    )
    with caplog.at_level("INFO", logger="relocalize.backend.smoother"):
        for k in range(n):
            m, r = chain.measurement[k], chain.measurement_covariance[k]
            spec = single[k]
            if spec is not None:
                m, r = spec[0][0], spec[0][1]
            backend.add_frame(
                1_000_000 + HZ_US * k,
                None if k == 0 else chain.delta[k],
                None if k == 0 else chain.delta_covariance[k],
                m,
                r,
            )
    result = backend.result(backend.smooth())
    assert result.counts["kidnaps_declared"] == 0
    assert result.counts["kidnaps_retracted"] >= 1
    retracted = [r.args[0] for r in caplog.records if "declaration retracted" in r.getMessage()]
    assert retracted and all(299 < int(k) <= 299 + 5 * 5 for k in retracted)  # type: ignore[index]
    after = range(299 + 5 * 5, n)
    assert np.max(np.linalg.norm(result.online_pose[after, :2] - chain.truth[after, :2], axis=1)) < 3.0


def low_confidence_run(
    chain: Chain, frames: range, rng: np.random.Generator, top_weight: float
) -> list[list[tuple[np.ndarray, np.ndarray, float]] | None]:
    """A look-alike run whose modes never include the true place (the trained mixture head's long wrong
    runs, docs/kidnap.md): mode 0 the look-alike place at ``top_weight``, mode 1 an unrelated place at
    half that, the rest of the probability left to the null component."""
    out: list[list[tuple[np.ndarray, np.ndarray, float]] | None] = [None] * len(chain.truth)
    for k in frames:
        wrong = compose(LOOK_ALIKE, chain.truth[k]) + rng.normal(0.0, [2.0, 2.0, 0.05])
        far = chain.truth[k] + np.array([150.0, -160.0, 0.0]) + rng.normal(0.0, [2.0, 2.0, 0.05])
        out[k] = [(wrong, WRONG_COV, top_weight), (far, WRONG_COV, top_weight / 2)]
    return out


@pytest.mark.parametrize("top_weight", [0.15, 0.6])
def test_a_run_below_the_evidence_weight_abstains(top_weight: float) -> None:
    """A consistent 30 s run with no mode near the track: declared when its most probable mode is
    confident, or with ``min_evidence_weight`` 0; below the evidence weight its frames abstain (counted)
    and nothing is declared. A teleport with confident modes is declared at the window either way."""
    chain = slow_chain(300, 16)
    measured = low_confidence_run(chain, range(100, 250), np.random.default_rng(8), top_weight)
    gated = KidnapConfig(min_evidence_weight=0.3)
    detector, found = run_detector(chain, measured, config=gated)
    if top_weight < 0.3:
        assert found == [] and detector.abstentions == 150
    else:
        assert found and found[0].frame == 100 + gated.window - 1 and detector.abstentions == 0
    _, found = run_detector(chain, measured, config=KidnapConfig(min_evidence_weight=0.0))
    assert found and found[0].frame == 100 + gated.window - 1


def test_min_evidence_weight_is_checked() -> None:
    with pytest.raises(ConfigError, match="min_evidence_weight"):
        KidnapDetector(KidnapConfig(min_evidence_weight=1.5))
