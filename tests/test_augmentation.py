"""Training augmentation (:class:`predictors.common.features.Augmentation`): off by default and
then bit-identical to the plain samples and losses; reflection, rotation, agent dropout and
history noise do what they say (and nothing else); draws are reproducible from the schedule,
from a feature cache, in DataLoader workers and across a resume; bad values are ConfigErrors;
the ``--augment-*`` options reach the trainer, and trainers that build their own samples refuse
them."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predictors.common.features import (
    Augmentation,
    FeatureConfig,
    TrainingSample,
    augment_window,
    prepared_candidates,
    training_draw,
    training_features,
    training_window,
)
from predictors.common.training import (
    DistributedBatchSampler,
    TrainConfig,
    _Samples,
    fit,
    training_runtime,
)
from predictors.thomas.config import ThomasConfig
from predictors.thomas.model import ARCH, VERSION, ThomasModel
from predictors.thomas.train import train
from thomas_env.cli import main
from thomas_env.data import write_case_file, write_osm
from thomas_env.errors import ConfigError
from thomas_env.testing import synthetic_scene

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CFG = FeatureConfig()
TINY = ThomasConfig().replace(
    encoder={"hidden": 16, "heads": 2, "a2a_layers": 1, "lane_layers": 1},
    decoder={"hidden": 16, "refine": (8, 16)},
    recombination={"hidden": 16, "heads": 2, "layers": 1},
    traj_hidden=32,
)
TINY_JSON = json.dumps({"encoder": {"hidden": 16, "heads": 2, "a2a_layers": 1, "lane_layers": 1},
                        "decoder": {"hidden": 16, "refine": [8, 16]},
                        "recombination": {"hidden": 16, "heads": 2, "layers": 1},
                        "traj_hidden": 32})
ALL = Augmentation(rotate=True, reflect=0.5, agent_dropout=0.3, history_noise=0.2,
                   heading_noise=0.05)
ARRAYS = ("agent_index", "pose", "speed", "hist", "static", "lane_ctr", "lane_nbr", "fut",
          "fut_valid", "loss_mask")
WINDOW = ("agent_index", "last_xy", "last_yaw", "present", "hx", "hy", "hyaw", "hvx", "hvy",
          "hv", "static", "lane_ctr", "fxy", "fval")


def _quiet(_msg):
    pass


def assert_same_features(a, b):
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert a.frame.agent == b.frame.agent and a.frame.yaw == b.frame.yaw
    assert np.array_equal(a.frame.origin, b.frame.origin)
    assert a.edges.keys() == b.edges.keys()
    for r in a.edges:
        assert np.array_equal(a.edges[r], b.edges[r]), r


def assert_same_window(a, b):
    for name in WINDOW:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.edges.keys() == b.edges.keys()
    for r in a.edges:
        assert np.array_equal(a.edges[r], b.edges[r]), r


@pytest.fixture(scope="module")
def bundled():
    from thomas_env.data import load_scenes

    return list(load_scenes(None, split="train", max_cases=6))


@pytest.fixture(scope="module")
def crowd():
    """A scene with 14 present agents, all with a logged horizon."""
    return synthetic_scene(num_agents=14, seed=7, late_entry=False)


def _draws(sample, scene, seed):
    prep = training_window(scene, sample.cfg)
    return prep, sample.draw(*prepared_candidates(prep), np.random.default_rng(seed))


# ------------------------------------------------------------------ off: exactly as before


def test_augmentation_off_is_the_plain_sample_bit_for_bit_and_draws_nothing(bundled):
    sample = TrainingSample(CFG)
    assert not sample.augment.active and not TrainConfig().augment.active
    for scene in [*bundled, synthetic_scene(num_agents=6, seed=3)]:
        for seed in range(3):
            r_plain, r_call, r_parts = (np.random.default_rng(seed) for _ in range(3))
            want = training_features(scene, CFG, r_plain)
            assert_same_features(sample(scene, r_call), want)
            prep = sample.window(scene)
            ref, loss, aug = sample.draw(*sample.candidates(scene), r_parts)
            assert aug is None
            assert_same_features(sample.build(prep, ref, loss, aug), want)
            # the generators are where training_features leaves them: no extra draw
            assert r_call.integers(1 << 62) == r_parts.integers(1 << 62) == \
                r_plain.integers(1 << 62)


def test_schedule_without_augmentation_is_the_pre_augmentation_schedule(bundled):
    sample = TrainingSample(CFG, max_agents=3)
    cands = [sample.candidates(s) for s in bundled]
    sampler = DistributedBatchSampler(len(bundled), batch_size=2, seed=4, sample=sample,
                                      candidates=cands.__getitem__)
    sampler.set_epoch(2)
    got = [item for step in sampler.plan() for mb in step for item in mb]
    # the schedule as it was written before augmentation existed
    rng = np.random.default_rng([4, 2])
    want = []
    for i in rng.permutation(len(bundled)):
        ref, loss = training_draw(*cands[i], rng, max_agents=3)
        want.append((int(i), ref, loss))
    assert [(i, r) for i, r, _, _ in got] == [(i, r) for i, r, _ in want]
    assert all(np.array_equal(a[2], b[2]) for a, b in zip(got, want, strict=True))
    assert all(a[3] is None for a in got)


def _fit_tiny(scenes, make_features, out, config=TrainConfig(epochs=2, batch_size=2, seed=1,
                                                                threads=1)):
    torch.manual_seed(0)
    model = ThomasModel(TINY)
    res = fit(model, scenes, make_features=make_features, arch=ARCH, version=VERSION,
              model_config=TINY.to_dict(), config=config, out=out, progress=False, log=_quiet)
    return res, torch.load(out, weights_only=True)


def test_training_without_augmentation_is_unchanged(tmp_path):
    """The sample path (TrainingSample, with its augmentation off) trains exactly as a
    make_features that knows nothing of augmentation, and the checkpoint's meta is the one
    written before augmentation existed (no ``augment`` key)."""
    scenes = [synthetic_scene(num_agents=5, seed=i) for i in range(3)]

    def plain(scene, rng):
        return training_features(scene, TINY.features, rng, max_agents=8)

    a, ck_a = _fit_tiny(scenes, TrainingSample(TINY.features), tmp_path / "a.pt")
    b, ck_b = _fit_tiny(scenes, plain, tmp_path / "b.pt")
    def losses(res):
        return [{k: v for k, v in h.items() if not k.endswith("seconds") and k != "world_size"}
                for h in res.history]

    assert losses(a) == losses(b) and len(losses(a)) == 2
    for key in ck_a["state_dict"]:
        assert torch.equal(ck_a["state_dict"][key], ck_b["state_dict"][key]), key
    assert "augment" not in ck_a["meta"]["train_config"]
    assert "augment" not in ck_b["meta"]["train_config"]


# ------------------------------------------------------------------ what each option does


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scene_seed=st.integers(0, 50), aug_seed=st.integers(0, 2**63 - 2))
def test_reflecting_twice_is_the_identity(scene_seed, aug_seed):
    prep = training_window(synthetic_scene(num_agents=6, seed=scene_seed), CFG)
    mirror = Augmentation(reflect=1.0)
    once = augment_window(prep, mirror, aug_seed, reference=None, loss_idx=np.zeros(0, int))
    twice = augment_window(once, mirror, aug_seed + 1, reference=None,
                           loss_idx=np.zeros(0, int))
    assert not np.array_equal(once.hy, prep.hy)
    assert_same_window(twice, prep)


def test_reflection_mirrors_positions_headings_velocities_and_lane_neighbours(bundled):
    scene = bundled[1]
    prep = training_window(scene, CFG)
    assert len(prep.edges["left"]) and len(prep.edges["right"])
    before = {n: np.copy(getattr(prep, n)) for n in WINDOW}
    m = augment_window(prep, Augmentation(reflect=1.0), 0, reference=None,
                       loss_idx=np.zeros(0, int))
    for n in WINDOW:  # a pure function: the (possibly cached) window is untouched
        assert np.array_equal(getattr(prep, n), before[n]), n
    assert np.array_equal(m.hx, prep.hx) and np.array_equal(m.hy, -prep.hy)
    assert np.array_equal(m.hyaw, -prep.hyaw)
    assert np.array_equal(m.hvx, prep.hvx) and np.array_equal(m.hvy, -prep.hvy)
    assert np.array_equal(m.lane_ctr[..., 1], -prep.lane_ctr[..., 1])
    assert np.array_equal(m.fxy[..., 1], -prep.fxy[..., 1])
    assert np.array_equal(m.edges["left"], prep.edges["right"])
    assert np.array_equal(m.edges["right"], prep.edges["left"])
    assert np.array_equal(m.edges["successor"], prep.edges["successor"])
    # the sample is the mirror image about the reference agent's heading line
    sample = TrainingSample(CFG, augment=Augmentation(reflect=1.0))
    ref, loss, seed = sample.draw(*prepared_candidates(prep), np.random.default_rng(1))
    a = sample.build(prep, ref, loss)  # no seed: not augmented
    b = sample.build(prep, ref, loss, seed)
    assert a.frame.agent == b.frame.agent == ref
    flip = np.array([1.0, -1.0], np.float32)
    np.testing.assert_allclose(b.pose[:, :2], a.pose[:, :2] * flip, atol=1e-4)
    np.testing.assert_allclose(np.cos(b.pose[:, 2]), np.cos(a.pose[:, 2]), atol=1e-5)
    np.testing.assert_allclose(np.sin(b.pose[:, 2]), -np.sin(a.pose[:, 2]), atol=1e-5)
    np.testing.assert_allclose(b.lane_ctr, a.lane_ctr * flip, atol=1e-4)
    np.testing.assert_allclose(b.fut, a.fut * flip, atol=1e-4)
    sign = np.array([1, -1, 1, -1, 1, 1], np.float32)  # x, y, cos, sin, speed, valid
    np.testing.assert_allclose(b.hist, a.hist * sign, atol=1e-5)
    np.testing.assert_array_equal(b.fut_valid, a.fut_valid)
    np.testing.assert_array_equal(b.loss_mask, a.loss_mask)


def test_rotation_turns_the_scene_frame_and_leaves_the_agent_frames(bundled):
    sample = TrainingSample(CFG, augment=Augmentation(rotate=True))
    angles = []
    for seed in range(8):
        prep, (ref, loss, aug) = _draws(sample, bundled[seed % len(bundled)], seed)
        a, b = sample.build(prep, ref, loss), sample.build(prep, ref, loss, aug)
        row = int(np.flatnonzero(b.agent_index == ref)[0])
        phi = float(b.pose[row, 2])  # the reference agent no longer heads along +x
        angles.append(phi)
        c, s = np.cos(phi), np.sin(phi)
        rot = np.array([[c, -s], [s, c]])
        np.testing.assert_allclose(b.pose[:, :2], a.pose[:, :2] @ rot.T, atol=2e-3)
        np.testing.assert_allclose(b.lane_ctr, a.lane_ctr @ rot.T, atol=2e-3)
        np.testing.assert_allclose(np.cos(b.pose[:, 2] - a.pose[:, 2] - phi), 1.0, atol=1e-5)
        np.testing.assert_allclose(b.hist, a.hist, atol=1e-5)
        np.testing.assert_allclose(b.fut, a.fut, atol=2e-3)
        for name in ("fut_valid", "loss_mask", "agent_index", "speed"):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    assert np.std(angles) > 0.5  # uniform angles, not a fixed offset


def test_history_noise_changes_the_past_history_only(bundled):
    noisy = TrainingSample(CFG, augment=Augmentation(history_noise=0.5, heading_noise=0.1))
    for seed, scene in enumerate(bundled[:3]):
        prep, (ref, loss, aug) = _draws(noisy, scene, seed)
        a, b = noisy.build(prep, ref, loss), noisy.build(prep, ref, loss, aug)
        observed = a.hist[:, :-1, 5] > 0
        assert observed.any()
        for ch in range(4):  # x, y, cos, sin of every observed past step moved
            assert np.all(a.hist[:, :-1, ch][observed] != b.hist[:, :-1, ch][observed]), ch
        np.testing.assert_array_equal(b.hist[..., 4:], a.hist[..., 4:])  # speed, validity
        np.testing.assert_array_equal(b.hist[:, -1], a.hist[:, -1])  # the current step
        np.testing.assert_array_equal(b.hist[:, :-1][~observed], a.hist[:, :-1][~observed])
        for name in ("fut", "fut_valid", "loss_mask", "pose", "speed", "lane_ctr", "lane_nbr"):
            np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=name)
        assert b.frame.agent == a.frame.agent and b.frame.yaw == a.frame.yaw
    # the noise's scale: past positions of observed steps move by about the std
    prep = training_window(bundled[0], CFG)
    d = augment_window(prep, Augmentation(history_noise=0.5), 3, reference=None,
                       loss_idx=np.zeros(0, int)).hx - prep.hx
    moved = d[:, :-1][prep.hv[:, :-1]]
    assert 0.4 < moved.std() < 0.6 and np.all(d[:, -1] == 0) and np.all(d[~prep.hv] == 0)


@pytest.mark.parametrize("random_reference", [True, False])
def test_dropout_keeps_loss_and_reference_agents_and_drops_the_fraction(crowd,
                                                                         random_reference):
    p = 0.3
    sample = TrainingSample(CFG, max_agents=2, random_reference=random_reference,
                            augment=Augmentation(agent_dropout=p))
    prep = training_window(crowd, CFG)
    present, cand = prepared_candidates(prep)
    rng = np.random.default_rng(0)
    context = dropped = 0
    for _ in range(200):
        ref, loss, aug = sample.draw(present, cand, rng)
        f = sample.build(prep, ref, loss, aug)
        kept = set(f.agent_index.tolist())
        assert set(loss.tolist()) <= kept  # loss agents are never dropped
        assert f.frame.agent in kept  # nor the reference agent
        if ref is not None:
            assert f.frame.agent == ref
        else:  # the barycentre rule's reference, fixed before dropout
            assert f.frame.agent == sample.build(prep, ref, loss).frame.agent
        assert int(f.loss_mask.sum()) == len(loss)
        protected = set(loss.tolist()) | {f.frame.agent}
        context += len(present) - len(protected)
        dropped += len(present) - len(kept)
    assert context > 1500
    assert abs(dropped / context - p) < 0.05


def _lane_key(c):
    return np.round(c, 9).tobytes()


def test_map_crop_leaves_a_loss_agent_off_the_lane_graph_and_keeps_the_rest_intact(bundled):
    prep = training_window(bundled[1], CFG)
    loss = prep.agent_index[:2]
    orig = {_lane_key(c): i for i, c in enumerate(prep.lane_ctr)}
    orig_edges = {r: {tuple(e) for e in prep.edges[r].tolist()} for r in prep.edges}
    cropped = off = 0
    for seed in range(40):
        out = augment_window(prep, Augmentation(map_crop=1.0), seed, reference=None,
                             loss_idx=loss)
        # agents, histories and futures untouched
        for name in ("agent_index", "last_xy", "hx", "hy", "hyaw", "fxy", "static"):
            assert np.array_equal(getattr(out, name), getattr(prep, name)), name
        m = out.lane_ctr.shape[0]
        assert 1 <= m <= prep.lane_ctr.shape[0]
        if m == prep.lane_ctr.shape[0]:
            continue
        cropped += 1
        # kept lanelets are original ones, in order, and their relations are the originals'
        idx = [orig[_lane_key(c)] for c in out.lane_ctr]
        assert idx == sorted(idx)
        for r, e in out.edges.items():
            assert e.dtype == np.int64 and (e < m).all()
            assert {(idx[a], idx[b]) for a, b in e.tolist()} == {
                x for x in orig_edges[r] if x[0] in idx and x[1] in idx}, r
        pts = out.lane_ctr.reshape(-1, 2)
        nearest = [np.hypot(*(pts - prep.last_xy[a]).T).min() for a in loss]
        off += max(nearest) > 3.0
    assert cropped >= 30  # a crop only fails to apply when it would take every lanelet
    assert off >= 10      # and then a loss agent's nearest lane point lies metres away


def test_map_crop_draws_from_its_own_stream(bundled):
    prep = training_window(bundled[0], CFG)
    loss = prep.agent_index[:1]
    base = augment_window(prep, ALL, 11, reference=None, loss_idx=loss)
    both = augment_window(prep, dataclasses.replace(ALL, map_crop=0.7), 11, reference=None,
                          loss_idx=loss)
    for name in ("agent_index", "hx", "hy", "hyaw", "last_yaw", "present"):
        assert np.array_equal(getattr(base, name), getattr(both, name)), name
    assert Augmentation(map_crop=0.5).active and "map_crop=0.5" in \
        Augmentation(map_crop=0.5).describe()
    assert augment_window(prep, Augmentation(map_crop=1.0), 0, reference=None,
                          loss_idx=np.zeros(0, int)) is not None  # no loss agent: no crop
    out = augment_window(prep, Augmentation(map_crop=1.0), 0, reference=None,
                         loss_idx=np.zeros(0, int))
    assert np.array_equal(out.lane_ctr, prep.lane_ctr)


def _path_points(prep, i):
    return np.concatenate([np.stack([prep.hx[i], prep.hy[i]], -1), prep.fxy[i]])


def test_speed_trend_retimes_moving_agents_along_their_paths():
    """Each moving agent keeps its path, current position and velocity; its step lengths
    change by a * dt^2 * (k + 1/2) for one acceleration a within the documented range (a
    straight-line fit leaves rounding), and its history speeds by a * k * dt."""
    from predictors.common.features import SPEED_TREND_ACCEL, SPEED_TREND_DT

    prep = training_window(synthetic_scene(num_agents=6, seed=0), CFG)
    h = prep.hx.shape[1]
    dt = SPEED_TREND_DT
    seen = set()
    for seed in range(6):
        out = augment_window(prep, Augmentation(speed_trend=1.0), seed, reference=None,
                             loss_idx=np.zeros(0, int))
        np.testing.assert_array_equal(out.hyaw, prep.hyaw)
        np.testing.assert_array_equal(out.fval, prep.fval)
        for i in range(prep.hx.shape[0]):
            assert (out.hx[i, -1], out.hy[i, -1]) == (prep.hx[i, -1], prep.hy[i, -1])
            assert (out.hvx[i, -1], out.hvy[i, -1]) == (prep.hvx[i, -1], prep.hvy[i, -1])
            d0 = np.hypot(*np.diff(_path_points(prep, i), axis=0).T)
            d1 = np.hypot(*np.diff(_path_points(out, i), axis=0).T)
            k = np.arange(d0.size) - (h - 1) + 0.5
            go = d1 > 1e-9  # the steps it still moves (a braking agent may come to a stop)
            assert go[: h - 1].all() and (np.diff(go.astype(int)) <= 0).all()
            slope, icpt = np.polyfit(k[go], (d1 - d0)[go], 1)
            a = slope / dt ** 2
            assert SPEED_TREND_ACCEL[0] - 1e-6 <= a <= SPEED_TREND_ACCEL[1] + 1e-6
            assert abs(icpt) < 1e-3
            assert np.abs((d1 - d0 - (slope * k + icpt))[go]).max() < 1e-3
            assert (d0[~go] + a * dt ** 2 * k[~go] <= 1e-3).all()
            v0, v1 = np.hypot(prep.hvx[i], prep.hvy[i]), np.hypot(out.hvx[i], out.hvy[i])
            kh = np.arange(-(h - 1), 1)
            np.testing.assert_allclose(v1, np.maximum(v0 + a * kh * dt, 0.0), atol=1e-3)
            seen.add(round(a, 6))
    assert len(seen) > 10  # one draw per agent and seed


def test_speed_trend_leaves_standing_agents_and_draws_from_its_own_stream():
    scene = synthetic_scene(num_agents=6, seed=0)
    tr = scene.trajectory
    x, y = tr.x.copy(), tr.y.copy()
    x[0], y[0] = x[0, 0], y[0, 0]  # agent 0 stands throughout
    vx, vy = tr.vx.copy(), tr.vy.copy()
    vx[0] = vy[0] = 0.0
    scene = dataclasses.replace(scene, trajectory=dataclasses.replace(tr, x=x, y=y, vx=vx,
                                                                      vy=vy))
    prep = training_window(scene, CFG)
    j = int(np.flatnonzero(prep.agent_index == 0)[0])
    out = augment_window(prep, Augmentation(speed_trend=1.0), 3, reference=None,
                         loss_idx=np.zeros(0, int))
    np.testing.assert_array_equal(_path_points(out, j), _path_points(prep, j))
    moved = [i for i in range(prep.hx.shape[0]) if i != j]
    assert all(not np.array_equal(_path_points(out, i), _path_points(prep, i)) for i in moved)
    # an agent with a gap in its observed history is left as it is
    valid = tr.valid.copy()
    valid[1, 3] = False
    gappy = training_window(dataclasses.replace(scene, trajectory=dataclasses.replace(
        tr, x=x, y=y, vx=vx, vy=vy, valid=valid)), CFG)
    g = int(np.flatnonzero(gappy.agent_index == 1)[0])
    assert not gappy.hv[g, 3] and gappy.hv[g, 4:].all()
    out_g = augment_window(gappy, Augmentation(speed_trend=1.0), 3, reference=None,
                           loss_idx=np.zeros(0, int))
    np.testing.assert_array_equal(_path_points(out_g, g), _path_points(gappy, g))
    np.testing.assert_array_equal(out_g.hvx[g], gappy.hvx[g])
    off = augment_window(prep, Augmentation(speed_trend=1e-12, rotate=True), 3,
                         reference=None, loss_idx=np.zeros(0, int))
    np.testing.assert_array_equal(off.fxy, prep.fxy)
    # the other options' draws do not change when the trend is turned on
    base = augment_window(prep, ALL, 11, reference=None, loss_idx=np.zeros(0, int))
    both = augment_window(prep, dataclasses.replace(ALL, speed_trend=0.7), 11,
                          reference=None, loss_idx=np.zeros(0, int))
    for name in ("agent_index", "hyaw", "last_yaw", "present"):
        assert np.array_equal(getattr(base, name), getattr(both, name)), name
    assert "speed_trend=0.7" in dataclasses.replace(ALL, speed_trend=0.7).describe()


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), p=st.floats(0.0, 1.0))
def test_dropout_property_never_drops_protected_agents(crowd, seed, p):
    sample = TrainingSample(CFG, max_agents=3, augment=Augmentation(agent_dropout=p))
    prep, (ref, loss, aug) = _draws(sample, crowd, seed)
    f = sample.build(prep, ref, loss, aug)
    assert {ref, *loss.tolist()} <= set(f.agent_index.tolist())
    if p == 1.0:
        assert set(f.agent_index.tolist()) == {ref, *loss.tolist()}


# ------------------------------------------------------------------ determinism


def test_same_seed_same_sample_and_options_draw_independently(bundled):
    sample = TrainingSample(CFG, augment=ALL)
    for seed, scene in enumerate(bundled[:3]):
        assert_same_features(sample(scene, np.random.default_rng(seed)),
                             sample(scene, np.random.default_rng(seed)))
        prep, (ref, loss, aug) = _draws(sample, scene, seed)
        assert_same_features(sample.build(prep, ref, loss, aug), sample(
            scene, np.random.default_rng(seed)))
    a = sample(bundled[0], np.random.default_rng(0))
    b = sample(bundled[0], np.random.default_rng(1))
    assert not np.array_equal(a.pose, b.pose)
    # turning one option on does not change another's draws (separate streams)
    prep = training_window(bundled[0], CFG)
    none = np.zeros(0, int)
    n1 = augment_window(prep, Augmentation(history_noise=0.3), 9, reference=None,
                        loss_idx=none)
    n2 = augment_window(prep, Augmentation(history_noise=0.3, rotate=True), 9,
                        reference=None, loss_idx=none)
    np.testing.assert_array_equal(n1.hx, n2.hx)


def test_cached_windows_give_the_same_augmented_samples(bundled, tmp_path):
    from predictors.common.cache import FeatureCache, build_cache
    from predictors.thomas.train import feature_config

    cfg = feature_config()
    build_cache(None, tmp_path / "c", cfg, split="train", max_scenes=len(bundled),
                predictor="thomas-v0", progress=False)
    cache = FeatureCache(tmp_path / "c")
    sample = TrainingSample(cfg, augment=ALL)
    cands = [sample.candidates(s) for s in bundled]
    plans = []
    for table in (cands.__getitem__, cache.candidates):
        sampler = DistributedBatchSampler(len(bundled), batch_size=2, seed=0, sample=sample,
                                          candidates=table)
        sampler.set_epoch(1)
        plans.append([item for step in sampler.plan() for mb in step for item in mb])
    assert [it[3] for it in plans[0]] == [it[3] for it in plans[1]]
    assert all(isinstance(it[3], int) for it in plans[0])
    from_scenes, from_cache = _Samples(bundled, sample), _Samples(cache, sample)
    for item in plans[0]:
        assert_same_features(from_cache[item], from_scenes[item])


def test_augmented_run_resumes_exactly_and_with_workers(tmp_path):
    scenes = [synthetic_scene(num_agents=6, seed=i) for i in range(4)]
    kw = {"batch_size": 2, "threads": 1, "progress": False, "config": TINY, "seed": 2,
          "val_scenes": []}
    logs = []
    with training_runtime(augment=ALL):
        a = train(scenes, epochs=2, out=tmp_path / "a.pt", log=_quiet, **kw)
        # interrupted after epoch 1, its samples built in a DataLoader worker process
        train(scenes, epochs=1, out=tmp_path / "b.pt", log=_quiet, workers=1, **kw)
    # --resume without augmentation options keeps the checkpoint's augmentation
    c = train(scenes, epochs=2, out=tmp_path / "c.pt", resume=tmp_path / "b.pt",
              log=logs.append, **kw)
    ck_a = torch.load(tmp_path / "a.pt", weights_only=True)
    ck_c = torch.load(tmp_path / "c.pt", weights_only=True)
    for key in ck_a["state_dict"]:
        assert torch.equal(ck_a["state_dict"][key], ck_c["state_dict"][key]), key
    assert a["history"][-1]["loss"] == c["history"][-1]["loss"]
    assert ck_c["meta"]["train_config"]["augment"] == dataclasses.asdict(ALL)
    assert not any("note:" in line for line in logs)
    # ... and differs from the plain run
    plain = train(scenes, epochs=2, out=tmp_path / "p.pt", log=_quiet, **kw)
    assert plain["history"][-1]["loss"] != a["history"][-1]["loss"]
    # resuming with another augmentation is allowed and noted
    logs.clear()
    with training_runtime(augment=Augmentation()):
        train(scenes, epochs=2, out=tmp_path / "d.pt", resume=tmp_path / "b.pt",
              log=logs.append, **kw)
    assert any("note: resumed with augmentation off" in line for line in logs)
    assert "augment" not in torch.load(tmp_path / "d.pt", weights_only=True)["meta"][
        "train_config"]


# ------------------------------------------------------------------ configuration


@pytest.mark.parametrize("kw", [{"reflect": -0.1}, {"reflect": 1.5}, {"agent_dropout": 2},
                                {"map_crop": 1.5}, {"speed_trend": -0.5},
                                {"history_noise": -1.0}, {"heading_noise": float("nan")},
                                {"rotate": 1}, {"reflect": "0.5"}])
def test_bad_values_are_config_errors(kw):
    with pytest.raises(ConfigError, match=f"Augmentation field {next(iter(kw))}"):
        Augmentation(**kw)


def test_train_config_takes_an_augmentation_or_its_dict():
    assert TrainConfig(augment={"reflect": 0.5}).augment == Augmentation(reflect=0.5)
    assert dataclasses.asdict(TrainConfig(augment=ALL))["augment"] == dataclasses.asdict(ALL)
    with pytest.raises(ConfigError, match="not a Augmentation field"):
        TrainConfig(augment={"mirror": 0.5})
    with pytest.raises(ConfigError, match="augment must be an Augmentation"):
        TrainConfig(augment=0.5)


def test_a_trainer_with_its_own_samples_refuses_augmentation(tmp_path):
    scenes = [synthetic_scene(num_agents=4, seed=0)]

    def own(scene, rng):
        return training_features(scene, TINY.features, rng)

    with pytest.raises(ConfigError, match=r"my-model-v0: its trainer builds its own training "
                                          r"samples .*reflect=0\.5"):
        fit(ThomasModel(TINY), scenes, make_features=own, arch=ARCH, version=VERSION,
            model_config=TINY.to_dict(), config=TrainConfig(augment=Augmentation(reflect=0.5)),
            meta={"predictor": "my-model-v0"}, progress=False, log=_quiet)


# ------------------------------------------------------------------ command line


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("interaction")
    scenes = [synthetic_scene(num_agents=4, seed=i) for i in range(3)]
    (root / "maps").mkdir()
    (root / "train").mkdir()
    write_osm(scenes[0].lanes, root / "maps" / "synthetic.osm")
    write_case_file(scenes, root / "train" / "synthetic_train.csv", kind="train")
    return root


def test_cli_augment_options_reach_fit_and_survive_a_resume(data_root, tmp_path, capsys):
    out = tmp_path / "ck.pt"
    base = ["train", "-p", "thomas-v0", "--data", str(data_root), "--no-val", "--threads",
            "1", "--quiet", "--json", "--out", str(out), "--batch-size", "2",
            "--model-config", TINY_JSON, "--device", "cpu"]
    assert main([*base, "--epochs", "1", "--augment-rotate", "--augment-reflect", "0.5",
                 "--augment-dropout", "0.2", "--augment-history-noise", "0.1",
                 "--augment-heading-noise", "0.02"]) == 0
    err = capsys.readouterr().err
    assert "augmentation: rotate, reflect=0.5, agent_dropout=0.2, history_noise=0.1, " \
           "heading_noise=0.02" in err
    meta = torch.load(out, weights_only=True)["meta"]
    assert meta["train_config"]["augment"] == {"rotate": True, "reflect": 0.5,
                                               "agent_dropout": 0.2, "history_noise": 0.1,
                                               "heading_noise": 0.02, "map_crop": 0.0,
                                               "speed_trend": 0.0}
    assert "--augment-reflect 0.5" in meta["command"] and "--augment-rotate" in meta["command"]
    # --resume without --augment-* keeps the run's augmentation
    assert main([*base, "--epochs", "2", "--resume", str(out)]) == 0
    err = capsys.readouterr().err
    assert "augmentation: rotate, reflect=0.5" in err and "note:" not in err
    assert torch.load(out, weights_only=True)["meta"]["train_config"]["augment"]["reflect"] == 0.5


@pytest.mark.parametrize("args, message", [
    (["--augment-reflect", "1.5"], "--augment-reflect 1.5 is out of range; allowed: a finite "
                                   "number in [0, 1]"),
    (["--augment-dropout", "-0.1"], "--augment-dropout -0.1 is out of range"),
    (["--augment-history-noise", "-2"], "--augment-history-noise -2.0 is out of range"),
    (["--augment-heading-noise", "nan"], "--augment-heading-noise nan is not finite"),
    (["--augment-speed-trend", "2"], "--augment-speed-trend 2.0 is out of range"),
])
def test_cli_bad_augment_values_exit_2(data_root, capsys, args, message):
    assert main(["train", "-p", "thomas-v0", "--data", str(data_root), *args]) == 2
    assert message in capsys.readouterr().err


def test_cli_trainer_with_its_own_samples_refuses_augmentation(data_root, capsys):
    assert main(["train", "-p", "thomas-conditional-v0", "--data", str(data_root), "--no-val",
                 "--epochs", "1", "--threads", "1", "--quiet", "--device", "cpu",
                 "--augment-dropout", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "thomas-conditional-v0: its trainer builds its own training samples" in err
