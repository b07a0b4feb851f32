"""The sigma law's fit (`answer-law --fit`) against answers drawn from a known law, and the
along / across split of an answer's error against its covariance by hand."""

from __future__ import annotations

import numpy as np

from bennunet_train.answerlaw import answers, fit_law


def test_the_fit_recovers_the_law_the_answers_were_drawn_from():
    # 3,000 answers at r 45-115 px and mismatch 0.001-0.004, Gaussian per axis: across
    # 0.2 (70 / r)^1.5 (mismatch / 0.002)^1.2 px, along 0.4x that
    rng = np.random.default_rng(11)
    n = 3000
    r = rng.uniform(45, 115, n)
    mis = np.exp(rng.uniform(np.log(0.001), np.log(0.004), n))
    s = 0.2 * (70 / r) ** 1.5 * (mis / 0.002) ** 1.2
    across = np.sqrt((rng.normal(0, 1, n) ** 2 + rng.normal(0, 1, n) ** 2) / 2) * s
    along = rng.normal(0, 1, n) * 0.4 * s
    p0, a, c, ratio = fit_law(r, mis, along, across)
    assert abs(p0 - 0.2) < 0.01 and abs(a - 1.5) < 0.15 and abs(c - 1.2) < 0.1 and abs(ratio - 0.4) < 0.02, (p0, a, c, ratio)
    # an isotropic draw fits a ratio of 1
    *_, one = fit_law(r, mis, rng.normal(0, 1, n) * s, across)
    assert abs(one - 1.0) < 0.05, one


def test_an_answer_s_error_is_split_along_its_own_line_of_sight():
    # the truth at (0, 10 km, 0), the answer 30 m farther out and 40 m across (+x); its
    # covariance 100 m^2 along y and 400 across: along 30 / 10, across rms per axis
    # 40 / sqrt(2) over 20
    truth = {"t_ns": "5", "true_x_m": "0", "true_y_m": "10000", "true_z_m": "0", "answer": "0"}
    ans = {"t_ns": "9", "answer": "1", "answer_at_ns": "5", "answer_x_m": "40", "answer_y_m": "10030", "answer_z_m": "0",
           "answer_cxx_m2": "400", "answer_cxy_m2": "0", "answer_cxz_m2": "0", "answer_cyy_m2": "100", "answer_cyz_m2": "0",
           "answer_czz_m2": "400", "answer_model_m2": "0", "refine_ncc": "0.998"}
    a = answers([truth, ans])
    u = np.array([40.0, 10030.0, 0.0]) / np.hypot(40.0, 10030.0)
    e = np.array([40.0, 30.0, 0.0])
    assert len(a.range_m) == 1 and abs(a.range_m[0] - 10000.0) < 1e-9
    assert abs(a.err_along[0] - e @ u) < 1e-9 and abs(a.err_along[0] - 30.0) < 0.2
    assert abs(a.err_across[0] - np.sqrt((e @ e - (e @ u) ** 2) / 2)) < 1e-9
    assert abs(a.sigma_along[0] - 10.0) < 0.01 and abs(a.sigma_across[0] - 20.0) < 0.01 and abs(a.mismatch[0] - 0.002) < 1e-12


def test_the_oracle_calibrates_each_band_and_direction_to_one_sigma():
    # 40 answers in two range bands, errors drawn at 0.2 (along) and 0.7 (across) of their
    # isotropic declared sigma near, 0.5 / 1.3 far: after the oracle every band's rms
    # error over its declared sigma is 1 in both directions, and the model variance
    # follows the covariance's trace
    from bennunet_train.answerlaw import oracle_rows, ratios

    rng = np.random.default_rng(3)
    rows = []
    for k in range(40):
        far = k % 2 == 1
        r_m = 14000.0 if far else 7000.0
        d = rng.normal(0, 1, 3)
        d /= np.linalg.norm(d)
        truth = d * r_m
        sigma = 10.0
        ka, kc = (0.5, 1.3) if far else (0.2, 0.7)
        e_across = rng.normal(0, 1, 3) * kc * sigma
        e_across -= (e_across @ d) * d
        z = truth + d * rng.normal(0, 1) * ka * sigma + e_across
        t = str(1000 + k)
        rows.append({"t_ns": t, "answer": "0", "true_x_m": repr(float(truth[0])), "true_y_m": repr(float(truth[1])), "true_z_m": repr(float(truth[2]))})
        rows.append({"t_ns": t + "9", "answer": "1", "answer_at_ns": t, "answer_x_m": repr(float(z[0])), "answer_y_m": repr(float(z[1])),
                     "answer_z_m": repr(float(z[2])), "answer_cxx_m2": "100", "answer_cxy_m2": "0", "answer_cxz_m2": "0",
                     "answer_cyy_m2": "100", "answer_cyz_m2": "0", "answer_czz_m2": "100", "answer_model_m2": "30",
                     "refine_ncc": "0.998"})
    new, scales = oracle_rows(rows)
    assert sorted(scales) == [0, 2], scales
    a = answers(new)
    for near in (True, False):
        m = (a.range_m < 9000.0) if near else (a.range_m >= 12000.0)
        n, along, across = ratios(a, m)
        assert n == 20 and abs(along - 1.0) < 1e-6 and abs(across - 1.0) < 1e-6, (near, n, along, across)
    model = np.array([float(r["answer_model_m2"]) for r in new if r["answer"] == "1"])
    trace = a.sigma_along ** 2 + 2 * a.sigma_across ** 2
    assert np.allclose(model / trace, 30.0 / 300.0), model / trace


def test_a_held_answer_is_declared_as_the_lane_declares_it():
    # an answer at 12 km with the law's isotropic sigma 20 m: held with (0.5, 0.02, 0.002
    # deg) it declares 10 m along its line of sight and sqrt(0.4^2 + (12 km x 0.002 deg)^2)
    # across it, by hand; a row without an answer is left as it was
    import numpy as np

    from bennunet_train.answerlaw import held_rows

    z = np.array([3000.0, -4000.0, 12000.0 * 0.8])
    z = z / np.linalg.norm(z) * 12000.0
    row = {"t_ns": "1", "answer": "1", "answer_x_m": str(z[0]), "answer_y_m": str(z[1]), "answer_z_m": str(z[2]), "answer_model_m2": "0"}
    for q, v in zip(("xx", "xy", "xz", "yy", "yz", "zz"), (400.0, 0.0, 0.0, 400.0, 0.0, 400.0)):
        row[f"answer_c{q}_m2"] = str(v)
    plain = {"t_ns": "2", "answer": "0", "answer_cxx_m2": ""}
    held, untouched = held_rows([row, plain], 0.5, 0.02, 0.002)
    assert untouched == plain
    c = np.array([[float(held[f"answer_c{a}{b}_m2" if a <= b else f"answer_c{b}{a}_m2"]) for b in "xyz"] for a in "xyz"])
    u = z / 12000.0
    across = np.sqrt((0.02 * 20.0) ** 2 + (12000.0 * np.radians(0.002)) ** 2)
    assert abs(np.sqrt(u @ c @ u) - 10.0) < 1e-9
    assert abs(np.sqrt((np.trace(c) - u @ c @ u) / 2.0) - across) < 1e-9
    w, _ = np.linalg.eigh(c)
    assert np.allclose(sorted(w), sorted([across**2, across**2, 100.0]))
