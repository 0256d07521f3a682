"""Association and tracking on synthetic scenes with known truth: random rigs, 1-6 people, noise, misses,
false positives, left/right swaps."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from polypose.match import assign_to_clusters, associate_frame, constrained_kmeans, enforce_min_views
from polypose.match.tracking import PersonTracker, identity_switches
from polypose.skeleton import COCO17
from polypose.testing import observe_people, random_people, random_rig


def _brute_force(cost, view, max_cost, min_views=1):
    """Best labelling by enumeration (each detection: a cluster or -1; one per view and cluster; a used cluster has
    at least ``min_views`` members; no pair costing more than ``max_cost``)."""
    D, K = cost.shape
    best, best_lab = np.inf, None
    for lab in itertools.product(range(-1, K), repeat=D):
        lab = np.array(lab)
        if any(((lab == k) & (view == v)).sum() > 1 for k in range(K) for v in set(view)):
            continue
        if any(0 < (lab == k).sum() < min_views for k in range(K)):
            continue
        if any(lab[d] >= 0 and cost[d, lab[d]] > max_cost for d in range(D)):
            continue
        c = sum(cost[d, lab[d]] if lab[d] >= 0 else max_cost for d in range(D))
        if c < best - 1e-12:
            best, best_lab = c, lab
    return best, best_lab


@pytest.mark.parametrize("seed", range(8))
def test_assignment_is_the_exact_optimum_under_rule_3(seed):
    rng = np.random.default_rng(seed)
    view = rng.integers(0, 3, 6)
    cost = rng.uniform(0, 1, (6, 3))
    lab = assign_to_clusters(cost, view, 0.6)
    total = sum(cost[d, lab[d]] if lab[d] >= 0 else 0.6 for d in range(6))
    best, _ = _brute_force(cost, view, 0.6)
    assert np.isclose(total, best)
    for k in range(3):
        members = view[lab == k]
        assert len(members) == len(set(members))  # Rule 3


@pytest.mark.parametrize("seed", range(8))
def test_the_integer_programme_is_the_exact_optimum_under_rules_1_to_3(seed):
    from polypose.match.constrained import assign_exact

    rng = np.random.default_rng(seed)
    view = rng.integers(0, 3, 6)
    cost = rng.uniform(0, 1, (6, 3))
    cost[rng.random(cost.shape) < 0.2] = np.inf  # forbidden pairs
    lab = assign_exact(cost, view, 0.6)
    total = sum(cost[d, lab[d]] if lab[d] >= 0 else 0.6 for d in range(6))
    best, _ = _brute_force(cost, view, 0.6, min_views=2)
    assert np.isclose(total, best)
    for k in range(3):
        members = view[lab == k]
        assert len(members) == len(set(members)) and len(members) != 1  # Rules 3 and 1


def test_rule_1_dissolves_single_view_clusters():
    assert enforce_min_views([0, 0, 1, 2, 2, -1]).tolist() == [0, 0, -1, 2, 2, -1]


def test_constrained_kmeans_separates_people_the_unconstrained_one_merges(rng):
    # 3 people x 4 views; two people have close features, but Rule 3 forbids putting both in one cluster
    truth = np.repeat(np.arange(3), 4)
    view = np.tile(np.arange(4), 3)
    means = np.array([[0.0, 0.0], [0.35, 0.0], [5.0, 5.0]])
    x = means[truth] + rng.normal(0, 0.1, (12, 2))
    init = np.array([[0.17, 0.0], [5.0, 5.0], [9.0, 9.0]])  # a poor start: one centre between the close pair
    labels, _ = constrained_kmeans(x, view, init)
    for k in set(labels.tolist()) - {-1}:
        assert len(set(view[labels == k])) == (labels == k).sum()
    pairs_same = [(labels[i] == labels[j]) == (truth[i] == truth[j]) for i in range(12) for j in range(i + 1, 12)
                  if labels[i] >= 0 and labels[j] >= 0]
    assert np.mean(pairs_same) >= 0.9 and (labels >= 0).mean() >= 0.9


def _pairwise_f1(labels, truth):
    real = truth >= 0
    idx = np.argwhere(real)
    tp = fp = fn = 0
    for (c1, p1), (c2, p2) in itertools.combinations(idx, 2):
        if c1 == c2:
            continue
        same_truth = truth[c1, p1] == truth[c2, p2]
        same_pred = labels[c1, p1] >= 0 and labels[c1, p1] == labels[c2, p2]
        tp += same_truth and same_pred
        fp += same_pred and not same_truth
        fn += same_truth and not same_pred
    return 2 * tp / max(2 * tp + fp + fn, 1)


def test_association_on_random_scenes():
    rng = np.random.default_rng(7)
    f1, fp_left, fp_total, sw_fixed, sw_total, err = [], 0, 0, 0, 0, []
    for _ in range(25):
        rig = random_rig(rng, n_cameras=int(rng.integers(3, 7)))
        people = random_people(rng, int(rng.integers(1, 7)))
        kp, conf, truth, swapped = observe_people(rng, rig, people, noise_px=2.0, miss_rate=0.1,
                                                  false_positives=2, swap_rate=0.1)
        a = associate_frame(rig, kp, conf, COCO17)
        f1.append(_pairwise_f1(a.labels, truth))
        fake = (truth == -1) & (conf > 0).any(-1)
        fp_total += fake.sum()
        fp_left += (fake & (a.labels == -1)).sum()
        sw_total += swapped.sum()
        sw_fixed += (swapped & a.swapped).sum()
        for k in range(len(a.points_3d)):  # each person's 3D against the truth it mostly came from
            t = truth[a.labels == k]
            if (t >= 0).any():
                err.append(np.nanmedian(np.linalg.norm(a.points_3d[k] - people[np.bincount(t[t >= 0]).argmax()],
                                                       axis=-1)))
    assert np.mean(f1) >= 0.97, np.mean(f1)
    assert fp_left / fp_total >= 0.85  # one-view ghosts stay unassigned
    assert sw_fixed / sw_total >= 0.6  # swapped detections recognised (symmetric poses cannot be)
    assert np.median(err) < 0.02  # metres, at 2 px noise


def test_tracking_keeps_identities_of_people_walking_past_each_other():
    rng = np.random.default_rng(3)
    rig = random_rig(rng, n_cameras=4)
    start = random_people(rng, 3, half_extent_m=1.0, min_separation_m=0.9)
    velocity = rng.normal(0, 0.8, (3, 1, 3)) * [1, 1, 0]  # m/s
    tracker = PersonTracker(fps=30.0)
    ids_of = {k: [] for k in range(3)}
    for t in range(60):
        people = start + velocity * t / 30
        kp, conf, truth, _ = observe_people(rng, rig, people, noise_px=2.0, miss_rate=0.1)
        prior = tracker.recent(t, 0.5)
        a = associate_frame(rig, kp, conf, COCO17, priors=prior)
        ids = tracker.update(t, a.points_3d)
        for k in range(len(a.points_3d)):
            tk = truth[a.labels == k]
            ids_of[int(np.bincount(tk[tk >= 0]).argmax())].append(ids[k])
    for k in range(3):
        assert identity_switches(np.array(ids_of[k])) == 0
        assert len(ids_of[k]) >= 57  # found in (almost) every frame
    assert len({v for ids in ids_of.values() for v in ids}) == 3


def test_tracker_reidentifies_after_a_gap_and_starts_new_far_away():
    tracker = PersonTracker(fps=25.0)
    person = random_people(np.random.default_rng(0), 1)
    assert tracker.update(0, person).tolist() == [0]
    assert tracker.update(20, person + [0.5, 0, 0]).tolist() == [0]  # 0.8 s unseen, moved 0.5 m: same person
    assert tracker.update(21, person + [3.0, 0, 0]).tolist() == [1]  # 2.5 m in one frame: somebody else


def test_a_track_kept_alive_by_a_few_joints_gates_its_other_joints_by_their_age():
    """Shelf 375-524 with a self-calibrated rig: a person walking at the edge was triangulated from their feet
    alone for 10 frames; the tracker kept the track alive with them, and the whole body, 0.5 m from where its
    other joints were last seen, then failed the one-frame gate and became a new person."""
    tracker = PersonTracker(fps=25.0)
    person = random_people(np.random.default_rng(1), 1)[0]  # (J, 3)
    walk = np.array([1.2, 0.0, 0.0]) / 25  # m per frame
    for t in range(5):
        assert tracker.update(t, (person + walk * t)[None]).tolist() == [0]
    feet = np.full_like(person, np.nan)
    feet[-2:] = person[-2:]
    for t in range(5, 15):
        assert tracker.update(t, (feet + walk * t)[None]).tolist() == [0]
    assert tracker.update(15, (person + walk * 15)[None]).tolist() == [0]  # the whole body again: same person
    assert tracker.update(16, (person + walk * 16 + [2.0, 0, 0])[None]).tolist() == [1]  # 2 m off: somebody else


def test_appearance_descriptor_properties():
    from polypose.match.appearance import PARTS, appearance_distance, describe_people

    img = np.zeros((400, 300, 3), np.uint8)
    img[:, :150] = (200, 30, 30)  # left half red, right half blue
    img[:, 150:] = (30, 30, 200)
    person = np.full((17, 2), np.nan)
    for name, xy in {"left_shoulder": (60, 100), "right_shoulder": (100, 100), "left_hip": (65, 200),
                     "right_hip": (95, 200), "left_knee": (65, 280), "left_ankle": (65, 360)}.items():
        person[COCO17.index(name)] = xy
    other = person + [150, 0]
    conf = np.where(np.isfinite(person).all(-1), 1.0, 0.0)
    d = describe_people(img, np.stack([person, other]), np.stack([conf, conf]), COCO17)
    assert d.shape == (2, len(PARTS), d.shape[-1])
    assert np.isfinite(d[0, 0]).all() and np.isnan(d[0, 1]).all()  # torso seen, left upper arm not
    assert np.allclose(np.nansum(d[0], -1)[[0, 5, 7]], 1.0)  # torso, left thigh, left shin
    assert appearance_distance(d[0], d[0]) < 1e-6 and appearance_distance(d[0], d[1]) > 0.9
    assert np.isnan(appearance_distance(d[0, 1:2], d[1, 1:2]))  # nothing shared


def test_appearance_separates_the_two_demo_people(pose2sim_multi, blazepose_models):
    from polypose.detect import detect_session
    from polypose.io.calibration import read_calibration
    from polypose.io.video import open_session
    from polypose.match.appearance import appearance_distance

    session = open_session([pose2sim_multi])
    dets = detect_session(session, workers=2).to_detections2d()
    rig = read_calibration(session.calibration)
    same, diff = [], []
    for t in range(0, 100, 10):
        a = associate_frame(rig, dets.keypoints[:, t], dets.confidence[:, t], dets.skeleton)
        items = [(c, p, a.labels[c, p]) for c in range(4) for p in range(dets.keypoints.shape[2]) if a.labels[c, p] >= 0]
        for (c1, p1, l1), (c2, p2, l2) in itertools.combinations(items, 2):
            if c1 != c2:
                d = float(appearance_distance(dets.appearance[c1, t, p1], dets.appearance[c2, t, p2]))
                (same if l1 == l2 else diff).append(d)
    auc = (np.array(same)[:, None] < np.array(diff)[None, :]).mean()
    assert auc >= 0.95, auc  # measured 0.994 over every 5th frame


def test_track_2d_follows_people_through_a_gap_and_across_slots():
    from polypose.match.tracking import track_2d

    rng = np.random.default_rng(1)
    T, J = 30, 17
    base = np.stack([rng.uniform(100, 200, (J, 2)), rng.uniform(600, 700, (J, 2))])  # two people far apart
    kp = np.full((T, 3, J, 2), np.nan)
    conf = np.zeros((T, 3, J))
    for t in range(T):
        order = rng.permutation(2)  # the detector lists them in any order
        for slot, k in enumerate(order):
            if k == 1 and 10 <= t < 13:
                continue  # person 1 unseen for 3 frames
            kp[t, slot] = base[k] + [2.0 * t, 0.0] + rng.normal(0, 1.0, (J, 2))
            conf[t, slot] = 0.9
    ids = track_2d(kp, conf)
    person = np.where(np.isfinite(kp[..., 0, 0]), (kp[..., 0, 0] > 400).astype(int), -1)
    for k in (0, 1):
        assert len(np.unique(ids[person == k])) == 1  # one id per person, through the gap
    assert len(np.unique(ids[ids >= 0])) == 2


def test_dense_dome_with_restricted_seeding_finds_everyone():
    from polypose.match.calibrated import seed_view_pairs
    from polypose.testing import dome_rig

    rng = np.random.default_rng(5)
    rig = dome_rig(20)
    allowed = seed_view_pairs(rig, 6)
    assert allowed.sum(1).min() >= 6 and allowed.sum() < 20 * 19 and (allowed == allowed.T).all()
    people = random_people(rng, 6)
    kp, conf, truth, _ = observe_people(rng, rig, people, false_positives=2)
    a = associate_frame(rig, kp, conf, COCO17)
    assert _pairwise_f1(a.labels, truth) >= 0.97
    assert len({int(np.bincount(truth[a.labels == k][truth[a.labels == k] >= 0]).argmax())
                for k in range(len(a.points_3d)) if (truth[a.labels == k] >= 0).any()}) == 6
