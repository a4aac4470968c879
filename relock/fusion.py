"""Multi-antenna fusion of per-antenna estimates (the paper's Section V), vectorised over tags.

Each reliable per-antenna estimate gives two candidates, itself and its mirror about that
antenna's height (the two-fold ambiguity of "Trajectory Planning of a Moving Robot Empowers
3D Localization of RFID Tags with a Single Antenna", Appendix). Either
- "kmeans": k-means over all candidates of a tag (k = antennas + 1, deterministic
  farthest-point start); the estimate is the centre of the most populated cluster (ties:
  more un-mirrored members, then smaller spread); or
- "exhaustive": one candidate per antenna, the combination with the least total pairwise
  distance; the estimate is its mean.
The covariance of a fused estimate is that of the mean of its (independent) members, with
mirrored members' covariance reflected in z. The joint alternative (one position shared by
all antennas' tracks) lives in ``relock.core`` since it is a solve, not a fusion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from relock.primitives import nan_to_num

_MIRROR_SIGN = np.outer([1.0, 1.0, -1.0], [1.0, 1.0, -1.0])  # M C M, M = diag(1, 1, -1)


@dataclass(frozen=True)
class Fused:
    """Fused estimates for T tags."""

    p: np.ndarray        # (T, 3) [m]; NaN where no reliable antenna
    cov: np.ndarray      # (T, 3, 3) [m^2]; inf where no reliable antenna
    n_used: np.ndarray   # (T,) candidates in the chosen cluster / combination
    members: np.ndarray  # (T, 2A) bool over candidates [originals..., mirrors...]


def candidates(p: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(T, 2A, 3): the A estimates followed by their mirrors about the heights h (T, A)."""
    m = p.copy()
    m[..., 2] = 2.0 * h - p[..., 2]
    return np.concatenate([p, m], axis=1)


def _member_cov(cov: np.ndarray) -> np.ndarray:
    return np.concatenate([cov, cov * _MIRROR_SIGN], axis=1)


def _finish(X: np.ndarray, C: np.ndarray, members: np.ndarray) -> Fused:
    cnt = members.sum(axis=1)
    w = members[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(w, nan_to_num(X), 0.0).sum(axis=1) / cnt[:, None]
        Cm = np.where(members[..., None, None], nan_to_num(C, posinf=1e300), 0.0).sum(1)
        cov = Cm / (cnt[:, None, None] ** 2)
    cov = np.where(cov >= 1e299, np.inf, cov)
    p[cnt == 0] = np.nan
    cov[cnt == 0] = np.inf
    return Fused(p=p, cov=cov, n_used=cnt, members=members)


def kmeans(X: np.ndarray, valid: np.ndarray, k: np.ndarray, n_iter: int = 50
           ) -> tuple[np.ndarray, np.ndarray]:
    """Batched Lloyd k-means. X (T, M, 3), valid (T, M), k (T,) clusters (<= M).

    Start: first valid point, then repeatedly the valid point farthest from the chosen
    centres. Returns labels (T, M) (-1 invalid) and centres (T, K, 3), K = max k.
    """
    T, M, _ = X.shape
    K = int(max(k.max(), 1)) if T else 1
    Xz = np.where(valid[..., None], X, 0.0)
    cent = np.zeros((T, K, 3))
    cact = np.zeros((T, K), bool)
    first = np.argmax(valid, axis=1)
    cent[:, 0] = Xz[np.arange(T), first]
    cact[:, 0] = valid.any(axis=1)
    mind = np.linalg.norm(Xz - cent[:, :1], axis=2)
    mind = np.where(valid, mind, -1.0)
    for j in range(1, K):
        nxt = np.argmax(mind, axis=1)
        on = (j < k) & (mind[np.arange(T), nxt] >= 0)
        cent[on, j] = Xz[np.arange(T), nxt][on]
        cact[on, j] = True
        dj = np.linalg.norm(Xz - cent[:, j:j + 1], axis=2)
        mind = np.where(on[:, None] & valid, np.minimum(mind, dj), mind)
    labels = np.full((T, M), -1)
    for _ in range(n_iter):
        d = np.linalg.norm(Xz[:, :, None, :] - cent[:, None, :, :], axis=3)  # (T, M, K)
        d = np.where(cact[:, None, :], d, np.inf)
        new = np.where(valid, np.argmin(d, axis=2), -1)
        if np.array_equal(new, labels):
            break
        labels = new
        onehot = (labels[..., None] == np.arange(K)) & valid[..., None]       # (T, M, K)
        cnt = onehot.sum(axis=1)
        s = np.einsum("tmk,tmj->tkj", onehot.astype(float), Xz)
        upd = cnt > 0
        cent = np.where(upd[..., None], s / np.maximum(cnt, 1)[..., None], cent)
    return labels, cent


def fuse_candidates(p: np.ndarray, h: np.ndarray, cov: np.ndarray, valid: np.ndarray,
                    method: str = "kmeans") -> Fused:
    """Fuse per-antenna estimates p (T, A, 3) at antenna heights h (T, A) [m], covariances
    cov (T, A, 3, 3), ``valid`` (T, A) (reliable estimates only) by "kmeans" or "exhaustive".
    """
    T, A, _ = p.shape
    X = candidates(nan_to_num(p), nan_to_num(h))
    V = np.concatenate([valid, valid], axis=1)
    C = _member_cov(cov)
    if method == "exhaustive":
        return _exhaustive(X, C, valid)
    if method != "kmeans":
        raise ValueError(f"fusion method={method!r}; allowed: kmeans, exhaustive")
    n = valid.sum(axis=1)
    k = np.where(n > 0, n + 1, 1)
    labels, cent = kmeans(X, V, k)
    K = cent.shape[1]
    onehot = (labels[..., None] == np.arange(K)) & V[..., None]          # (T, 2A, K)
    cnt = onehot.sum(axis=1)                                              # (T, K)
    orig = onehot[:, :A].sum(axis=1)
    d2 = np.linalg.norm(X[:, :, None, :] - cent[:, None, :, :], axis=3) ** 2
    sse = np.where(onehot, d2, 0.0).sum(axis=1)
    # lexicographic choice: most members, then most originals, then smallest spread
    score = cnt * 1e6 + orig * 1e3 - np.minimum(sse, 999.0)
    score = np.where(cnt > 0, score, -np.inf)
    best = np.argmax(score, axis=1)
    members = onehot[np.arange(T), :, best]
    return _finish(X, C, members)


def _exhaustive(X: np.ndarray, C: np.ndarray, valid: np.ndarray) -> Fused:
    T, M, _ = X.shape
    A = M // 2
    combos = (np.arange(2 ** A)[:, None] >> np.arange(A)[None, :]) & 1     # (Q, A) 0=orig
    idx = np.arange(A)[None, :] + A * combos                               # (Q, A)
    P = X[:, idx]                                                          # (T, Q, A, 3)
    dd = np.linalg.norm(P[:, :, :, None, :] - P[:, :, None, :, :], axis=4)  # (T, Q, A, A)
    vv = valid[:, None, :, None] & valid[:, None, None, :]
    total = np.where(vv, dd, 0.0).sum(axis=(2, 3))                          # (T, Q)
    # combos that flip an invalid antenna are duplicates: forbid them
    flips_invalid = (combos[None, :, :] == 1) & ~valid[:, None, :]
    total = np.where(flips_invalid.any(axis=2), np.inf, total)
    best = np.argmin(total, axis=1)                                        # ties: lowest
    chosen = idx[best]                                                     # (T, A)
    members = np.zeros((T, M), bool)
    rows = np.repeat(np.arange(T), A)
    members[rows, chosen.ravel()] = valid.ravel()
    return _finish(X, C, members)
