import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracking.learning.nn import NNClassifier, PatchSet, normalise_rows, parzen_weight, relative_similarity


def patches(rng, n, side=15):
    return rng.normal(0, 1, (n, side, side)).astype(np.float32)


def test_a_patch_is_most_similar_to_itself():
    rng = np.random.default_rng(0)
    P = patches(rng, 30)
    rows = normalise_rows(P)
    ncc = rows @ rows.T
    assert (np.argmax(ncc, axis=1) == np.arange(30)).all()
    np.testing.assert_allclose(np.diag(ncc), 1.0, atol=1e-5)
    nn = NNClassifier(max_positives=50).fit(P, np.ones(30, int))
    sp, sn = nn.similarities(P)
    np.testing.assert_allclose(sp, 1.0, atol=1e-5)
    assert (sn == 0).all()
    assert (nn.similarities(patches(rng, 10))[0] < 0.9).all()


@settings(max_examples=40, deadline=None)
@given(a=st.floats(0.05, 20.0), b=st.floats(-100.0, 100.0), form=st.sampled_from(["ratio", "distance"]))
def test_similarity_invariant_to_brightness_and_contrast(a, b, form):
    rng = np.random.default_rng(1)
    P, N, Q = patches(rng, 5), patches(rng, 5), patches(rng, 8)
    nn = NNClassifier(form=form).fit(np.concatenate([P, N]), np.r_[np.ones(5, int), np.zeros(5, int)])
    np.testing.assert_allclose(nn.relative_similarity(a * Q + b), nn.relative_similarity(Q), atol=1e-5)
    np.testing.assert_allclose(nn.relative_similarity(a * P + b), 1.0 if form == "distance" else nn.relative_similarity(P),
                               atol=1e-5)


@pytest.mark.parametrize("form", ["ratio", "distance"])
def test_relative_similarity_orders_positives_above_negatives(form):
    rng = np.random.default_rng(2)
    P, N = patches(rng, 10), patches(rng, 10)
    thr = 0.55 if form == "ratio" else 0.65  # the ratio form squeezes scores towards 0.5..0.67
    nn = NNClassifier(threshold=thr, form=form).fit(np.concatenate([P, N]), np.r_[np.ones(10, int), np.zeros(10, int)])
    near_p = P + 0.3 * patches(rng, 10)
    near_n = N + 0.3 * patches(rng, 10)
    assert nn.relative_similarity(near_p).min() > 0.5 > nn.relative_similarity(near_n).max()
    assert (nn.predict(near_p) == 1).all() and (nn.predict(near_n) == 0).all()
    p = nn.predict_proba(near_p)
    np.testing.assert_allclose(p.sum(1), 1.0)


def test_relative_similarity_edge_cases():
    np.testing.assert_allclose(relative_similarity([1.0, 0.0, 0.8], [0.5, 0.5, 0.0], "ratio"), [1 / 1.5, 0.0, 1.0])
    np.testing.assert_allclose(relative_similarity([1.0, 0.0, 0.8, 1.0], [0.5, 0.5, 0.8, 1.0], "distance"),
                               [1.0, 0.0, 0.5, 0.5])
    with pytest.raises(ValueError):
        relative_similarity([1.0], [0.0], "cosine")


def test_flat_patch_is_neither():
    nn = NNClassifier().fit(patches(np.random.default_rng(3), 4), [1, 1, 0, 0])
    sp, sn = nn.similarities(np.full((1, 15, 15), 7.0))
    assert sp[0] == pytest.approx(0.5) and sn[0] == pytest.approx(0.5)


def test_sets_stay_at_their_caps_over_many_samples():
    rng = np.random.default_rng(4)
    nn = NNClassifier(max_positives=50, max_negatives=30, n_protected=1, random_state=rng)
    first = patches(rng, 1)
    nn.fit(first, [1])
    rows_before = nn.positives_.rows
    for _ in range(100):  # 10000 samples in batches of 100
        nn.partial_fit(patches(rng, 100), rng.integers(0, 2, 100))
    assert nn.positives_.n == 50 and nn.negatives_.n == 30
    assert nn.positives_.rows is rows_before and nn.positives_.rows.shape == (50, 225)
    assert nn.positives_.n_seen + nn.negatives_.n_seen == 10001
    np.testing.assert_array_equal(nn.positives_.data[0], normalise_rows(first)[0])  # the birth patch stays


def test_reservoir_keeps_a_uniform_sample_of_the_stream():
    rng = np.random.default_rng(5)
    s = PatchSet(cap=200, dim=1, n_protected=0)
    for i in range(0, 20000, 100):
        s.add(np.arange(i, i + 100, dtype=np.float32)[:, None], rng)
    kept = s.data[:, 0]
    assert s.n == 200 and len(np.unique(kept)) == 200
    # Uniform over the stream: about half from each half (binomial sd ~ 7 of 100).
    assert 70 <= (kept < 10000).sum() <= 130
    assert (kept >= 19000).sum() <= 25  # the latest do not crowd out the rest


def test_parzen_weight_is_gaussian_in_box_units():
    pred = np.array([100.0, 50.0, 20.0, 10.0])
    w = parzen_weight(np.array([[100, 50, 20, 10], [120, 50, 20, 10], [100, 60, 20, 10], [140, 50, 20, 10]]), pred, 1.0)
    np.testing.assert_allclose(w, [1.0, np.exp(-0.5), np.exp(-0.5), np.exp(-2.0)])
    assert parzen_weight(np.array([[120, 50, 20, 10]]), pred, 2.0)[0] == pytest.approx(np.exp(-0.125))
