"""Every experiment script runs with --quick, writes its CSV and figure, and shows its point."""

import csv
import importlib.util
import pathlib

import numpy as np

EXPERIMENTS = pathlib.Path(__file__).parent.parent / "experiments"


def run_experiment(name, out):
    spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(["--quick", "--out", str(out)])


def read_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_mc_1d(tmp_path):
    run_experiment("mc_1d", tmp_path)
    assert (tmp_path / "mc_1d.png").stat().st_size > 10_000
    rows = read_rows(tmp_path / "mc_1d.csv")
    assert set(rows[0]) == {"method", "N", "mean", "variance", "stderr"}
    by = {}
    for r in rows:
        by.setdefault(r["method"], []).append((int(r["N"]), float(r["variance"])))
    assert set(by) == {"uniform", "stratified", "importance"}
    slope = {}
    for method, pts in by.items():
        n, v = np.array(pts).T
        slope[method] = np.polyfit(np.log(n), np.log(v), 1)[0]
    # Uniform and importance sampling: variance ∝ 1/N. With 128 trials each
    # point's variance has ≈ 12 % relative error; the fitted slope over 10
    # octaves is within ±0.1 of -1 by a wide margin.
    assert abs(slope["uniform"] + 1) < 0.1
    assert abs(slope["importance"] + 1) < 0.1
    assert slope["stratified"] < -1.5
    # Both variance reductions beat uniform at the largest N: the true ratio is 5x
    # for importance sampling and > 1000x for stratification.
    last = {m: dict(pts)[max(dict(pts))] for m, pts in by.items()}
    assert last["importance"] < last["uniform"] / 2
    assert last["stratified"] < last["uniform"] / 100


def test_fit_brdf(tmp_path):
    result = run_experiment("fit_brdf", tmp_path)
    for name in ("fit_brdf_image.png", "fit_brdf_lobes.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    rows = read_rows(tmp_path / "fit_brdf_image.csv")
    assert {"stage", "step", "loss", "white_r", "exponent", "relerr_kd"} <= set(rows[0])
    lm = [float(r["loss"]) for r in rows if r["stage"] == "fixed_key_levenberg_marquardt"]
    # Levenberg-Marquardt records accepted points only: its loss never increases.
    assert lm[-1] < lm[0] and np.all(np.diff(lm) <= 1e-6 * lm[0])
    gn = [r for r in rows if r["stage"] == "gauss_newton"]
    assert 1 <= len(gn) - 1 <= 8  # the default method: a few steps
    summary = read_rows(tmp_path / "fit_brdf_summary.csv")
    assert len(summary) == 16 and all(float(r["noise_floor_sd"]) > 0 for r in summary)
    # Decorrelated Gauss-Newton is unbiased: every parameter within its noise floor
    # (|z| < 4.89, a false-alarm rate of 1e-6 per parameter; fixed seed).
    assert all(abs(float(r["z"])) < 4.89 for r in summary)
    assert result["image"]["gn"].converged
    lobes = read_rows(tmp_path / "fit_brdf_lobes.csv")
    assert {(r["model"], r["compression"]) for r in lobes} == {
        (m, c) for m in ("Phong", "BlinnPhong") for c in ("None", "cbrt")
    }
    # The GGX paint is outside both families: no fit is exact, every fit beats no model.
    assert all(0.05 < float(r["relative_rms_error"]) < 1.0 for r in lobes)
    assert set(result) == {"image", "lobes", "summary"}


def test_light_tracing(tmp_path):
    run_experiment("light_tracing", tmp_path)
    assert (tmp_path / "light_tracing.png").stat().st_size > 10_000
    rows = {(r["scene"], r["region"]): r for r in read_rows(tmp_path / "light_tracing.csv")}
    ratio = {region: float(rows[("caustic", region)]["path_over_light"]) for _, region in rows}
    # The experiment's point, at --quick's equal spp (measured: path/light error 1.02 on
    # the caustic, 0.36 on the diffuse rest, 0.47 on the glass, where the light tracer's
    # error is its bias): light tracing gains most on the caustic, path tracing wins on
    # the diffuse surfaces and on the glass that the light tracer cannot see.
    assert ratio["caustic on the floor"] > 2 * ratio["diffuse elsewhere"]
    assert ratio["diffuse elsewhere"] < 1 and ratio["glass seen directly"] < 1


def test_bdpt(tmp_path):
    run_experiment("bdpt", tmp_path)
    for name in ("bdpt.png", "bdpt_pyramid.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    rmse = {(r["method"], r["region"]): float(r["rmse"]) for r in read_rows(tmp_path / "bdpt.csv")}
    # BDPT beats the path tracer on the caustic and the light tracer on the glass.
    assert rmse[("BDPT", "caustic on the floor")] < rmse[("path tracing", "caustic on the floor")]
    glass = "glass sphere seen directly"
    assert rmse[("BDPT", glass)] < rmse[("light tracing", glass)]


def test_photon_mapping(tmp_path):
    result = run_experiment("photon_mapping", tmp_path)
    assert (tmp_path / "photon_mapping.png").stat().st_size > 10_000
    tradeoff = read_rows(tmp_path / "photon_mapping_tradeoff.csv")
    assert {"paths", "k", "relative_bias_rms", "relative_std", "theory_std"} <= set(tradeoff[0])
    # Noise against blur: at every photon count the noise of a lookup falls with k, as
    # 1/sqrt(k - 2) (8 maps: each standard deviation is known to ~25 %; k = 4 has a heavy
    # tail and is left out of the comparison).
    for paths in {r["paths"] for r in tradeoff}:
        rows = sorted((r for r in tradeoff if r["paths"] == paths), key=lambda r: int(r["k"]))
        std = np.array([float(r["relative_std"]) for r in rows])
        theory = np.array([float(r["theory_std"]) for r in rows])
        assert std[-1] < std[0] / 3
        assert np.all(np.abs(std[1:] / theory[1:] - 1.0) < 0.5), (paths, std, theory)
    # SPPM is consistent: its error against the light-traced reference falls with the
    # passes and ends above the reference's own noise (which would hide the rest).
    sppm = read_rows(tmp_path / "photon_mapping_sppm.csv")
    error = np.array([float(r["rmse_less_reference_noise"]) for r in sppm])
    assert error[-1] < 0.5 * error[0] and error[-1] > 0.0, error
    assert result["rate"] < -0.2, result["rate"]
    images = {r["image"]: r for r in read_rows(tmp_path / "photon_mapping_images.csv")}
    assert float(images["light-traced reference"]["rmse"]) < float(images["SPPM"]["rmse"])
    # Error against time: SPPM after every pass and path tracing after every chunk (BDPT:
    # full runs only, its compile is 18 s), on the same pixels against the same reference.
    # Each one's error falls from its first point to its last (seen: to 0.27 of it for
    # SPPM, 0.52 for path tracing, whose caustic is heavy-tailed; noise alone would fall to
    # 0.25 over 16x the samples). The seconds are the machine's: nothing is asserted on them.
    timed = read_rows(tmp_path / "photon_mapping_error_vs_time.csv")
    assert set(timed[0]) == {"method", "spp", "seconds", "rmse", "rmse_less_reference_noise"}
    curves = {}
    for r in timed:
        curves.setdefault(r["method"], []).append(r)
    assert set(curves) == {"SPPM", "path tracing"}
    assert [int(r["spp"]) for r in curves["SPPM"]] == [int(r["pass"]) for r in sppm]
    for method, rows in curves.items():
        spp = [int(r["spp"]) for r in rows]
        assert len(spp) >= 8 and spp == sorted(spp), (method, spp)
        error = [float(r["rmse_less_reference_noise"]) for r in rows]
        assert error[-1] < 0.75 * error[0], (method, error)
