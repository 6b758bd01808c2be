#!/usr/bin/env python3
"""Golden vectors for the multi-task (intrinsic coregionalisation) GP, computed with GPyTorch.

Usage: multitask_golden.py SEED OUT.json   (multitask_golden.json beside this file: seed 11)

Regenerate (Python 3.11; the versions the committed file was made with are in its "meta"):

    python3 -m venv /tmp/mtgv
    /tmp/mtgv/bin/pip install torch==2.15.0 gpytorch==1.15.2 numpy==2.4.6
    /tmp/mtgv/bin/python -W ignore tests/golden/multitask_golden.py 11 tests/golden/multitask_golden.json

tests/gp_golden/multitask.rs checks phenoplan's gp::MultitaskGp against the file to 1e-8 relative.

Model (GPyTorch's Hadamard multi-task GP): k((x, t), (x', t')) = ScaleKernel(MaternKernel(nu=1.5,
ARD)) (x, x') * IndexKernel(t, t'), IndexKernel's B = covar_factor covar_factor^T + diag(var),
i.e. s * B[t, t'] * m32(x, x'; l) with B = W W^T + diag(kappa). Observation i of trait t has
noise variance noise_var[i] + nugget[t]; the prior mean is a constant per trait. Data are
heterotopic: every trait is missing at some training plots.

Everything is float64. The posterior comes from a gpytorch.models.ExactGP in eval mode with a
FixedNoiseGaussianLikelihood; the log marginal likelihood is gpytorch's MultivariateNormal
log_prob of the training targets under the prior plus noise, and its gradient is torch autograd
through GPyTorch's kernels (chain rule through the softplus constraints to the log parameters).
dLML/dB (the entries of B taken as independent) is autograd w.r.t. a leaf B multiplying the
same GPyTorch spatial kernel matrix; for the full-B case it is cross-checked against
IndexKernel's covar_factor gradient.
"""
import json
import sys

import gpytorch
import numpy as np
import torch

torch.set_default_dtype(torch.float64)
seed, out = int(sys.argv[1]), sys.argv[2]
rng = np.random.default_rng(seed)
torch.manual_seed(seed)

T, DIM = 3, 2


def heterotopic_data(n_plots, n_test_plots):
    """Plots in [0, 10]^2, three correlated traits; each trait missing at some plots."""
    x = rng.uniform(0, 10, size=(n_plots + n_test_plots, DIM))
    g = np.sin(0.7 * x[:, 0]) * 4 + np.cos(0.4 * x[:, 1]) * 3
    h = np.cos(0.5 * x[:, 0] + 0.3 * x[:, 1]) * 2
    truth = np.stack([20 + g + h, 5 + 0.6 * g - h, -3 - 0.8 * g + 0.5 * h], axis=1)
    while True:
        present = rng.uniform(size=(n_plots, T)) < 0.65
        counts = present.sum(axis=0)
        if present.any(axis=1).all() and (counts >= 4).all() and (counts < n_plots).all():
            break
    tx, tt, ty, tv = [], [], [], []
    for p in range(n_plots):
        for t in range(T):
            if present[p, t]:
                v = float(rng.choice([0.05, 0.4]))
                tx.append(x[p]); tt.append(t); tv.append(v)
                ty.append(truth[p, t] + rng.normal(0, np.sqrt(v)))
    # queries: every trait at the new plots, and the traits missing at two training plots
    sx, st = [], []
    for p in range(n_plots, n_plots + n_test_plots):
        for t in range(T):
            sx.append(x[p]); st.append(t)
    for p in range(n_plots):
        missing = [t for t in range(T) if not present[p, t]]
        if missing and len(st) < 3 * n_test_plots + 3:
            sx.append(x[p]); st.append(missing[0])
    return (np.array(tx), np.array(tt), np.array(ty), np.array(tv), np.array(sx), np.array(st))


class HadamardGP(gpytorch.models.ExactGP):
    def __init__(self, train_x, train_i, train_y, likelihood, spatial, index, task_means):
        super().__init__((train_x, train_i), train_y, likelihood)
        self.spatial, self.index = spatial, index
        self.task_means = task_means  # the constant prior mean of each trait

    def forward(self, x, i):
        covar = self.spatial(x).mul(self.index(i))
        return gpytorch.distributions.MultivariateNormal(self.task_means[i.reshape(-1)], covar)


def positive_raw(v):
    """softplus^-1, GPyTorch's Positive() constraint."""
    v = torch.as_tensor(v, dtype=torch.float64)
    return v + torch.log(-torch.expm1(-v))


def dlog(raw_param, grad, constraint):
    """dLML/dlog v from dLML/draw through v = constraint.transform(raw)."""
    raw = raw_param.detach().clone().requires_grad_(True)
    v = constraint.transform(raw)
    (jac,) = torch.autograd.grad(v.sum(), raw)  # elementwise transform: the diagonal
    return (grad / jac * v.detach()).tolist()


def modules(s2, ls, w, kappa):
    spatial = gpytorch.kernels.ScaleKernel(gpytorch.kernels.MaternKernel(nu=1.5, ard_num_dims=DIM))
    spatial.raw_outputscale.data = positive_raw(s2)
    spatial.base_kernel.raw_lengthscale.data = positive_raw(ls).reshape(1, DIM)
    index = gpytorch.kernels.IndexKernel(num_tasks=T, rank=w.shape[1])
    index.covar_factor.data = torch.tensor(w)
    index.raw_var.data = positive_raw(kappa)
    return spatial, index


def lml_and_grads(spatial, index, tx, ti, ty, noise_var, log_nug, means, nug_idx):
    for p in list(spatial.parameters()) + list(index.parameters()) + [log_nug, means]:
        p.grad = None
    with gpytorch.settings.fast_computations(False, False, False), \
            gpytorch.settings.max_cholesky_size(10**6):
        covar = spatial(tx).mul(index(ti)).to_dense()
        nug = torch.exp(log_nug)[nug_idx]
        prior = gpytorch.distributions.MultivariateNormal(
            means[ti.reshape(-1)], covar + torch.diag(noise_var + nug))
        lml = prior.log_prob(ty)
    lml.backward()
    return float(lml)


def dlml_db(spatial, index, tx, ti, ty, noise_var, nug, means):
    """dLML/dB with B a leaf (its T^2 entries independent), same spatial kernel."""
    b = index.covar_matrix.to_dense().detach().clone().requires_grad_(True)
    with gpytorch.settings.fast_computations(False, False, False), \
            gpytorch.settings.max_cholesky_size(10**6):
        kx = spatial(tx).to_dense().detach()
        idx = ti.reshape(-1)
        covar = kx * b[idx][:, idx]
        prior = gpytorch.distributions.MultivariateNormal(
            means.detach()[idx], covar + torch.diag(noise_var + nug))
        lml = prior.log_prob(ty)
    (g,) = torch.autograd.grad(lml, b)
    return g.numpy()


def numpy_check(name, s2, ls, b, tx, tt, ty, noise, means, sx, st, k_tt, mean, cov, lml):
    """The same quantities in plain numpy (dense solves), to 1e-10: GPyTorch added no jitter."""
    def k(a, ta, c, tc):
        r = np.sqrt((((a[:, None, :] - c[None, :, :]) / ls) ** 2).sum(-1))
        return s2 * (1 + np.sqrt(3) * r) * np.exp(-np.sqrt(3) * r) * b[np.ix_(ta, tc)]
    c = k(tx, tt, tx, tt) + np.diag(noise)
    ks = k(tx, tt, sx, st)
    res = ty - means[tt]
    alpha = np.linalg.solve(c, res)
    np.testing.assert_allclose(ks, k_tt, rtol=1e-10, err_msg=name)
    np.testing.assert_allclose(means[st] + ks.T @ alpha, mean, rtol=1e-10, err_msg=name)
    post = k(sx, st, sx, st) - ks.T @ np.linalg.solve(c, ks)
    np.testing.assert_allclose(post, cov, rtol=1e-9, atol=1e-12 * np.abs(cov).max(), err_msg=name)
    want = -0.5 * res @ alpha - 0.5 * np.linalg.slogdet(c)[1] - 0.5 * len(ty) * np.log(2 * np.pi)
    np.testing.assert_allclose(want, lml, rtol=1e-12, err_msg=name)


def case(name, rank, shared_nugget, full_b, n_plots=14, n_test_plots=4):
    tx, tt, ty, tv, sx, st = heterotopic_data(n_plots, n_test_plots)
    s2 = float(rng.uniform(0.5, 3.0))
    ls = rng.uniform(1.5, 5.0, size=DIM)
    if full_b:
        a = rng.normal(size=(T, T))
        b_full = a @ a.T + np.diag(rng.uniform(0.3, 1.0, size=T)) * 3
        kappa = np.full(T, 0.25)
        w = np.linalg.cholesky(b_full - np.diag(kappa))  # IndexKernel of rank T giving b_full
    else:
        w = rng.normal(0, 2.0, size=(T, rank))
        kappa = rng.uniform(0.2, 1.5, size=T)
    nugget = [float(rng.uniform(0.01, 0.2))] if shared_nugget else rng.uniform(0.01, 0.3, size=T).tolist()
    means_v = rng.uniform(-5, 15, size=T)
    spatial, index = modules(s2, ls, w, kappa)
    X, I = torch.tensor(tx), torch.tensor(tt, dtype=torch.long).reshape(-1, 1)
    Y, V = torch.tensor(ty), torch.tensor(tv)
    SX, SI = torch.tensor(sx), torch.tensor(st, dtype=torch.long).reshape(-1, 1)
    log_nug = torch.tensor(np.log(nugget), requires_grad=True)
    means = torch.tensor(means_v, requires_grad=True)
    nug_idx = torch.zeros(len(tt), dtype=torch.long) if shared_nugget else torch.tensor(tt)

    lml = lml_and_grads(spatial, index, X, I, Y, V, log_nug, means, nug_idx)
    g_b = dlml_db(spatial, index, X, I, Y, V, torch.exp(log_nug).detach()[nug_idx], means)
    grad = {
        "log_outputscale": dlog(spatial.raw_outputscale, spatial.raw_outputscale.grad,
                                spatial.raw_outputscale_constraint),
        "log_lengthscales": dlog(spatial.base_kernel.raw_lengthscale,
                                 spatial.base_kernel.raw_lengthscale.grad,
                                 spatial.base_kernel.raw_lengthscale_constraint)[0],
        "log_nugget": log_nug.grad.tolist(),
        "means": means.grad.tolist(),
        "coregionalization": g_b.tolist(),
    }
    if full_b:
        # IndexKernel's covar_factor gradient is 2 G W (G symmetric): G = 1/2 dW W^-1
        g_from_factor = 0.5 * index.covar_factor.grad.numpy() @ np.linalg.inv(w)
        assert np.allclose(g_from_factor, g_b, rtol=1e-9, atol=1e-9 * np.abs(g_b).max()), name
    else:
        grad["w"] = index.covar_factor.grad.tolist()
        grad["log_kappa"] = dlog(index.raw_var, index.raw_var.grad, index.raw_var_constraint)

    # posterior of the latent f through GPyTorch's exact prediction strategy
    noise = (V + torch.exp(log_nug).detach()[nug_idx]).detach()
    likelihood = gpytorch.likelihoods.FixedNoiseGaussianLikelihood(noise=noise, learn_additional_noise=False)
    model = HadamardGP(X, I, Y, likelihood, spatial, index, means.detach())
    model.eval()
    with torch.no_grad(), gpytorch.settings.fast_pred_var(False), \
            gpytorch.settings.fast_computations(False, False, False), \
            gpytorch.settings.max_cholesky_size(10**6):
        f = model(SX, SI)
        mean, cov = f.mean.numpy(), f.covariance_matrix.numpy()
        var = f.variance.numpy()
        k_train_test = (spatial(X, SX).mul(index(I, SI))).to_dense().numpy()
        b_matrix = index.covar_matrix.to_dense().numpy()

    numpy_check(name, s2, ls, b_matrix, tx, tt, ty, tv + np.exp(log_nug.detach().numpy())[nug_idx.numpy()],
                means_v, sx, st, k_train_test, mean, cov, lml)
    coreg = {"b": b_matrix.tolist()} if full_b else {"w": w.tolist(), "kappa": kappa.tolist()}
    return {
        "name": name,
        "traits": T,
        "rank": int(w.shape[1]),
        "kernel": {"outputscale": s2, "lengthscales": ls.tolist()},
        "coregionalization": coreg,
        "b_matrix": b_matrix.tolist(),
        "nugget": nugget[0] if shared_nugget else nugget,
        "means": means_v.tolist(),
        "train_x": tx.tolist(), "train_traits": tt.tolist(), "train_y": ty.tolist(),
        "noise_var": tv.tolist(),
        "test_x": sx.tolist(), "test_traits": st.tolist(),
        "kernel_train_test": k_train_test.tolist(),
        "posterior_mean": mean.tolist(),
        "posterior_var": var.tolist(),
        "posterior_cov": cov.tolist(),
        "log_marginal_likelihood": lml,
        "lml_grad": grad,
    }


cases = [
    case("rank1_per_trait_nugget", rank=1, shared_nugget=False, full_b=False),
    case("rank2_shared_nugget", rank=2, shared_nugget=True, full_b=False),
    case("rank2_per_trait_nugget", rank=2, shared_nugget=False, full_b=False, n_plots=20),
    case("full_b_per_trait_nugget", rank=T, shared_nugget=False, full_b=True),
]
meta = {
    "generator": "tests/golden/multitask_golden.py",
    "seed": seed,
    "torch": torch.__version__,
    "gpytorch": gpytorch.__version__,
    "numpy": np.__version__,
}
with open(out, "w") as fh:
    json.dump({"meta": meta, "cases": cases}, fh, indent=1)
    fh.write("\n")
