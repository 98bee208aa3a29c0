r"""The lecture's first Monte Carlo study: ∫_0^1 √(1 − x²) dx = π/4 three ways.

- uniform:    X ~ U[0, 1),                          samples f(X)
- stratified: one jittered point per stratum,       samples f((i + U_i)/N)
- importance: X ~ p(x) = 1.5 − x (shaped like f),   samples f(X)/p(X);
              X = (3 − √(9 − 8U))/2 inverts the CDF 1.5x − x²/2.

All three are unbiased. Var[f(U)] = 2/3 − π²/16 ≈ 0.0498, Var[f/p] ≈ 0.0099
(5× lower), and stratification converges faster than 1/N.

    python experiments/mc_1d.py [--quick] [--out results]

writes results/mc_1d.csv (method, N, mean, variance, stderr: the mean and
variance of the N-sample estimate over independent trials, and the standard
error of that mean) and results/mc_1d.png (the estimate with ±σ bands, and
variance vs N on log-log axes with the 1/N reference line).
"""

import sys

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from _common import parse_args, write_csv  # noqa: E402

from mcrender import mc  # noqa: E402

EXACT = np.pi / 4


def f(x):
    return jnp.sqrt(jnp.clip(1.0 - x * x, 0.0, None))


ESTIMATORS = {
    "uniform": mc.uniform_estimator(f),
    "stratified": mc.stratified_estimator(f),
    "importance": mc.importance_estimator(
        f, lambda u: (3 - jnp.sqrt(9 - 8 * u)) / 2, lambda x: 1.5 - x
    ),
}


def main(argv=None):
    args = parse_args(__doc__.splitlines()[0], argv)
    max_log2, trials = (10, 128) if args.quick else (16, 1024)
    counts = [2**k for k in range(1, max_log2 + 1)]
    key = jax.random.key(args.seed)
    rows, curves = [], {}
    for i, (name, estimator) in enumerate(ESTIMATORS.items()):
        c = mc.convergence(estimator, jax.random.fold_in(key, i), counts, trials)
        curves[name] = c
        for n, mean, var, se in zip(c["N"], c["mean"], c["variance"], c["stderr"], strict=True):
            rows.append(dict(method=name, N=int(n), mean=mean, variance=var, stderr=se))
    write_csv(args.out / "mc_1d.csv", rows)
    plot(curves, args.out / "mc_1d.png")
    for name, c in curves.items():
        print(
            f"{name:11s} N={int(c['N'][-1]):6d}  mean={c['mean'][-1]:.6f}  "
            f"variance={c['variance'][-1]:.3e}  (exact {EXACT:.6f})"
        )
    return curves


def plot(curves, path):
    fig, (ax_est, ax_var) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, c in curves.items():
        sigma = np.sqrt(c["variance"])
        (line,) = ax_est.semilogx(c["N"], c["mean"], "o-", ms=3, label=name)
        ax_est.fill_between(
            c["N"], c["mean"] - sigma, c["mean"] + sigma, color=line.get_color(), alpha=0.15
        )
        ax_var.loglog(c["N"], c["variance"], "o-", ms=3, color=line.get_color(), label=name)
    ax_est.axhline(EXACT, color="k", lw=0.8, ls="--", label="π/4")
    ax_est.set(
        xlabel="N (samples per estimate)",
        ylabel="estimate ± σ",
        title="∫₀¹ √(1−x²) dx: mean over trials ± one σ of one estimate",
    )
    n = curves["uniform"]["N"]
    v0 = curves["uniform"]["variance"][0] * n[0]
    ax_var.loglog(n, v0 / n, "k--", lw=0.8, label="1/N")
    ax_var.set(xlabel="N", ylabel="Var[estimate]", title="variance vs N")
    for ax in (ax_est, ax_var):
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
