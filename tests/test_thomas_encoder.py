"""Shared encoder pieces: features in the scene/agent frames, local lane context, neighbour
attention, batching, agent-order equivariance."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from predictors.common.encoder import EncoderConfig, SceneEncoder
from predictors.common.features import (
    FeatureConfig,
    build_features,
    collate,
    snapshot_frame,
    training_features,
)
from predictors.common.layers import (
    NeighbourSelfAttention,
    RelativeSelfAttention,
    gather_pairs,
    nearest_agents,
    relative_pose,
)
from thomas_env.datatypes import LaneGraph, Snapshot
from thomas_env.geometry import from_frame
from thomas_env.testing import synthetic_scene

pytestmark = pytest.mark.usefixtures("one_torch_thread")

FC = FeatureConfig()


def test_history_and_targets_are_in_each_agents_frame():
    scene = synthetic_scene(num_agents=5, seed=0)
    rng = np.random.default_rng(0)
    f = training_features(scene, FC, rng)
    assert f.hist.shape == (f.num_agents, 10, 6)
    # the last history step is the agent's own origin, heading along +x
    np.testing.assert_allclose(f.hist[:, -1, :2], 0.0, atol=1e-6)
    np.testing.assert_allclose(f.hist[:, -1, 2:4], [[1.0, 0.0]] * f.num_agents, atol=1e-6)
    # the future target, mapped back through agent and scene frames, is the logged future
    a = 0
    i = f.agent_index[a]
    x, y, yaw = f.pose[a]
    c, s = np.cos(yaw), np.sin(yaw)
    fut = f.fut[a]
    scene_xy = np.stack([c * fut[:, 0] - s * fut[:, 1] + x, s * fut[:, 0] + c * fut[:, 1] + y], -1)
    orig = from_frame(scene_xy, f.frame.origin, f.frame.yaw)
    tr = scene.trajectory
    logged = np.stack([tr.x[i, 10:], tr.y[i, 10:]], -1)
    np.testing.assert_allclose(orig, logged, atol=1e-3)


def test_local_lane_context_is_near_the_constant_velocity_path():
    scene = synthetic_scene(num_agents=4, seed=1)
    f = build_features(Snapshot.from_scene(scene), FeatureConfig(lane_neighbors=8))
    pts = f.lane_ctr.reshape(-1, 2).astype(np.float64)
    snap = Snapshot.from_scene(scene)
    for a in range(f.num_agents):
        i = f.agent_index[a]
        v = np.array([snap.history.vx[i, -1], snap.history.vy[i, -1]])
        c, s = np.cos(-f.frame.yaw), np.sin(-f.frame.yaw)
        reach = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]]) * 3.0  # scene frame, 3 s
        d = pts - f.pose[a, :2]
        t = np.clip(d @ reach / (reach @ reach), 0, 1)
        dist = np.hypot(*(d - t[:, None] * reach).T)  # distance to the 3 s path segment
        chosen = f.lane_nbr[a]
        assert len(set(chosen.tolist())) == 8
        others = np.setdiff1d(np.arange(len(pts)), chosen)
        assert dist[chosen].max() <= dist[others].min() + 1e-4
        assert np.all(np.diff(dist[chosen]) >= -1e-4)  # nearest first


def test_neighbour_attention_equals_full_attention_when_everyone_is_a_neighbour():
    torch.manual_seed(0)
    full = RelativeSelfAttention(16, heads=2)
    local = NeighbourSelfAttention(16, heads=2)
    local.load_state_dict(full.state_dict())
    enc = torch.nn.Linear(5, 16)
    h = torch.randn(2, 5, 16)
    pose = torch.randn(2, 5, 3) * 10
    mask = torch.ones(2, 5, dtype=torch.bool)
    mask[1, 3:] = False
    out_full = full(h, enc(relative_pose(pose, 50.0)), mask)
    nbr, nbr_mask = nearest_agents(pose, mask, 32)
    assert (nbr[:, :, 0] == torch.arange(5)).all()  # self first
    out_local = local(h, enc(gather_pairs(pose, nbr, 50.0)), nbr, nbr_mask)
    torch.testing.assert_close(out_local[mask], out_full[mask], atol=1e-5, rtol=1e-5)


def test_encoder_batches_scenes_and_is_equivariant_to_agent_order():
    torch.manual_seed(0)
    enc = SceneEncoder(EncoderConfig(hidden=16, heads=2, a2a_layers=1), FC).eval()
    s1 = synthetic_scene(num_agents=6, seed=2)
    s2 = dataclasses.replace(synthetic_scene(num_agents=3, seed=3), lanes=LaneGraph.empty())
    f1 = build_features(Snapshot.from_scene(s1), FC)
    f2 = build_features(Snapshot.from_scene(s2), FC)
    with torch.no_grad():
        both = enc(collate([f1, f2])).agent
        one = enc(collate([f1])).agent
        two = enc(collate([f2])).agent
        torch.testing.assert_close(both[: f1.num_agents], one, atol=1e-5, rtol=0)
        torch.testing.assert_close(both[f1.num_agents:], two, atol=1e-5, rtol=0)
        rev = s1.take_agents(np.arange(s1.num_agents)[::-1])
        fr = build_features(Snapshot.from_scene(rev), FC)
        out = enc(collate([fr])).agent
    # same agents, reversed order, same encodings (the reference agent is the same one)
    assert snapshot_frame(Snapshot.from_scene(rev)).agent == s1.num_agents - 1 - f1.frame.agent
    ids1 = s1.agents.ids[f1.agent_index]
    ids2 = rev.agents.ids[fr.agent_index]
    order = [list(ids2).index(i) for i in ids1]
    torch.testing.assert_close(out[order], one, atol=1e-4, rtol=0)
