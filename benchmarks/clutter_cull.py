"""How much of the diffuse clutter term an error-bounded cull could skip, on the
warehouse's reads.

    python benchmarks/clutter_cull.py [--robots 4] [--calls 40] [--eps 1e-3]

Records the reads' links (`Channel.forward` of the vector env's report calls, Warehouse-v1,
driving straight on) and, for a sample of links, every scatterer's exact term t_j (the numpy
reference) and two bounds on |t_j|: with the patch's peak gain, sqrt(G0)·λ·sqrt(σ)·a_tag /
((4π)^1.5 d1 d2) (|t·e| <= a_tag), and with the patch's gain toward the scatterer. A cull that
drops scatterers whose bounds sum to at most eps·|h| (h the link's exact channel) keeps the
phase within asin(eps) rad and the amplitude within 20 log10(1 + eps) dB whatever the dropped
terms' phases; the best such cull drops the smallest bounds first. Prints the fraction of
scatterers it could drop (given |h| exactly, an upper bound on any certified cull) and
|diffuse| / |h|.
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--calls", type=int, default=40, help="report calls to record")
    ap.add_argument("--eps", type=float, default=1e-3, help="tolerance relative to |h|")
    a = ap.parse_args()
    import gymnasium as gym

    from relock.primitives import C0_M_S
    from sim.envs import WAREHOUSE_ID, register_envs
    from sim.radio.channel import Channel

    register_envs()
    rec: list[tuple] = []
    forward = Channel.forward

    def recording(self, a_pos, R, t_pos, t_axis, freq, vis, return_paths=False,
                  scatterers=None):
        out = forward(self, a_pos, R, t_pos, t_axis, freq, vis, return_paths, scatterers)
        if return_paths and len(rec) < a.calls:  # a report call (the powered sets: not)
            rec.append((self, a_pos.copy(), R.copy(), t_pos.copy(), t_axis.copy(),
                        np.broadcast_to(freq, a_pos.shape[:1]).copy(), scatterers,
                        out[0].copy()))
        return out

    Channel.forward = recording  # type: ignore[method-assign]
    n = a.robots
    env = gym.make_vec(WAREHOUSE_ID, num_envs=n, vectorization_mode="vector_entry_point",
                       decision_period_s=0.05).unwrapped
    env.reset(seed=0)
    for _ in range(2000):
        env.step(np.tile([1.0, 0.0], (n, 1)))
        if len(rec) >= a.calls:
            break
    Channel.forward = forward  # type: ignore[method-assign]
    frac_peak, frac_gain, rel = [], [], []
    J = 0
    for ch, a_pos, R, t_pos, t_axis, freq, sets, h in rec[5:]:
        lam = C0_M_S / freq
        prm = ch._prm()
        g0, q, back, tag_amp, sq_rcs = prm[0], prm[1], prm[2], prm[4], prm[5]
        for i in range(0, a_pos.shape[0], max(1, a_pos.shape[0] // 20)):
            if sets is None:
                S, ph = ch.scatterer_pos_m, ch.scatterer_phase_rad
            else:
                f, c = int(sets[2][i]), int(sets[3][i])
                S, ph = sets[0][f:f + c], sets[1][f:f + c]
            J = S.shape[0]
            H = abs(h[i])
            if J == 0 or H == 0:
                continue
            sl = slice(i, i + 1)
            terms = np.array([ch._diffuse_set(a_pos[sl], R[sl], t_pos[sl], t_axis[sl],
                                              lam[sl], S[j:j + 1], ph[j:j + 1])[0]
                              for j in range(J)])
            d1 = np.linalg.norm(S - a_pos[i], axis=1)
            d2 = np.linalg.norm(t_pos[i] - S, axis=1)
            c = np.clip(((S - a_pos[i]) / d1[:, None]) @ R[i][:, 2], 0.0, 1.0)
            g = g0 * np.where(c > 0, np.maximum(c ** q, back), back)
            k = lam[i] * sq_rcs * tag_amp / (4 * np.pi) ** 1.5 / (d1 * d2)
            b_peak, b_gain = np.sqrt(g0) * k, np.sqrt(g) * k
            assert bool((np.abs(terms) <= b_gain * (1 + 1e-9)).all()), "a bound that fails"
            for b, out in ((b_peak, frac_peak), (b_gain, frac_gain)):
                out.append(np.count_nonzero(np.cumsum(np.sort(b)) <= a.eps * H) / J)
            rel.append(abs(terms.sum()) / H)
    print(f"links {len(rel)}, {J} scatterers per reader, eps {a.eps:g} "
          f"(phase <= {np.arcsin(a.eps):.2g} rad, amplitude <= "
          f"{20 * np.log10(1 + a.eps):.2g} dB)")
    print(f"scatterers a certified cull could drop (|h| known exactly): with the peak gain "
          f"{100 * np.mean(frac_peak):.1f} % (median {100 * np.median(frac_peak):.1f} %), "
          f"with the gain toward each scatterer {100 * np.mean(frac_gain):.1f} % "
          f"(median {100 * np.median(frac_gain):.1f} %)")
    print(f"|diffuse term| / |h|: median {np.median(rel):.3f}, 90th percentile "
          f"{np.quantile(rel, 0.9):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
