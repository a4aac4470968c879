"""Compiled kernels of the reader (numba), each beside its Python reference path.

- ``gen2_run``: the slot walk of ``sim.radio.gen2.Gen2Inventory.run`` (Q-algorithm, dynamic
  or fixed Q, rounds, flags of every session, T4) on array state. Same draws in the same
  order, same arithmetic (no fast-math): the reads are identical to the Python walk's.
  ``gen2_run_rows``: the walks of many inventories (rows of stacked state) in one call.
- ``csr_gather``, ``report_values``: ``ReaderBatch._report``'s gather of each read's reflection
  paths and its link budget, noise, flips, losses and quantisation after the channel (the
  same draws; values equal to the numpy path's but for the last bit of log10 / atan2).
- ``diffuse_terms``: the channel's diffuse clutter term (``Channel._diffuse``), every link
  over its own reader's scatterers, so that one call serves the readers of a whole batch
  (the same operations per term; values equal but for the last bits of the sums; the
  phases' sines and cosines of each link in one SIMD pass, ``_sincos_into``);
  ``los_terms``: the line-of-sight term of every link likewise.
- ``segment_hits``: the box crossings of ``sim.radio.scene.segment_transmission``'s
  segments by a walk through a 3D grid (the numpy broad phase's crossings, the same slab
  test; the transmissions then in numpy, so the same values), each walk ended at a metal
  box or below a transmission floor.

Compiled on first call and cached on disk (``cache=True``: numba's ``__pycache__`` beside
this file, or ``NUMBA_CACHE_DIR``). This module imports numba: callers import it only when
``relock.backend.use_numba`` says so.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["NEED_OUTPUT", "NEED_UNIFORMS", "SINCOS_MAX_ARG", "csr_gather", "diffuse_terms",
           "gen2_run", "gen2_run_rows", "los_terms", "report_values", "segment_hits", "sincos"]

#: ``gen2_run`` stopped before a slot: fewer uniforms left than the slot may draw
NEED_UNIFORMS = 1
#: ... or the output arrays are full
NEED_OUTPUT = 2

jit = numba.njit(cache=True, error_model="numpy", nogil=True)
helper = numba.njit(cache=True, error_model="numpy", nogil=True, inline="always")


@helper
def _slot_replies(r: int, n_left: int, u: float) -> int:
    """``sim.radio.gen2.slot_replies`` (the same operations)."""
    if r == 0:
        return 0
    if n_left <= 1:
        return r
    p = 1.0 / n_left
    q = 1.0 - p
    pk = q ** float(r)
    cum = pk
    if u < cum:
        return 0
    ratio = p / q
    k = 0
    while k < r:
        pk *= (r - k) / (k + 1) * ratio
        k += 1
        cum += pk
        if u < cum:
            return k
    return r


@jit
def gen2_run(flag: np.ndarray, flag_set: np.ndarray, ahead: np.ndarray, passed: np.ndarray,
             pw: np.ndarray, u: np.ndarray, out_tags: np.ndarray, out_times: np.ndarray,
             slots: np.ndarray, si: np.ndarray, sf: np.ndarray, pf: np.ndarray,
             s1: bool, dual: bool, start_before_s: float, end_by_s: float) -> int:
    """Slots that start before ``start_before_s`` and end by ``end_by_s`` [s].

    State (updated in place): flag, flag_set (n_tags,); ahead, passed (n_tags,) int with
    their lengths; pw (P,) powered tags ascending; u (U,) uniforms; slots (3,) counts;
    si = [slot, n_slots, q_round, n_ahead, n_passed, ui, replies, target_b, n_out],
    sf = [t, qfp, command, query_time]; pf = [q_c (0 for fixed Q), query_rep, base_empty,
    base_coll, base_single (``LinkTiming.gaps_s``: T4 applied), query, query_adjust,
    s1_persistence [s], stop at a round's end (> 0: return once a round is over)].
    s1: expire S1 flags at each Query (S0, S2, S3 flags change only by reads here; their
    power fallbacks are ``Gen2Inventory.set_powered``'s, on the same arrays). Reads go to
    out_tags, out_times from si[8] on. Returns 0 (done), ``NEED_UNIFORMS`` or
    ``NEED_OUTPUT`` (stopped at a slot boundary: top up and call again)."""
    slot, n_slots, q_round = si[0], si[1], si[2]
    na, npass, ui, replies, target_b, n_out = si[3], si[4], si[5], si[6], si[7], si[8]
    t, qfp, command, query_time = sf[0], sf[1], sf[2], sf[3]
    c, rep, base_empty, base_coll, base_single = pf[0], pf[1], pf[2], pf[3], pf[4]
    nu = u.shape[0]
    status = 0
    while t < start_before_s:
        if slot >= n_slots:                       # Query: a new round
            if s1:
                for k in pw:
                    if flag[k] and t - flag_set[k] >= pf[7]:
                        flag[k] = False
                query_time = t
            na = 0
            for k in pw:
                if flag[k] == (target_b != 0):
                    ahead[na] = k
                    na += 1
            npass = 0
            command = pf[5]
            replies = 0
            q_round = int(math.floor(qfp + 0.5))
            n_slots = 1 << q_round
            slot = 0
        r = na
        if r and nu - ui < r + 1:
            status = 1
            break
        if n_out >= out_tags.shape[0]:
            status = 2
            break
        if r:
            uu = u[ui]
            ui += 1
            n_left = n_slots - slot
            if n_left <= 1:
                n = r
            elif uu < (1.0 - 1.0 / n_left) ** float(r):   # no reply
                n = 0
            else:
                n = _slot_replies(r, n_left, uu)
        else:
            n = 0
        if n == 0:
            t_next = t + command + base_empty
            if t_next > end_by_s:
                if r > 0:
                    ui -= 1                          # the slot is not walked
                break
            slots[0] += 1
            qfp = qfp - c if qfp > c else 0.0
        else:
            t_next = t + command + (base_single if n == 1 else base_coll)
            if t_next > end_by_s:
                ui -= 1
                break
            first = -1
            for _ in range(n):                       # n uniform picks without replacement
                i = int(u[ui] * r)
                ui += 1
                k = ahead[i]
                if n == 1:
                    first = k
                else:
                    passed[npass] = k
                    npass += 1
                ahead[i] = ahead[na - 1]
                na -= 1
                r -= 1
            replies += 1
            if n == 1:
                slots[1] += 1
                out_tags[n_out] = first
                out_times[n_out] = t_next
                n_out += 1
                flag[first] = not flag[first]
                flag_set[first] = t_next
            else:
                slots[2] += 1
                qfp = qfp + c if qfp < 15.0 - c else 15.0
        t = t_next
        command = rep
        slot += 1
        if int(qfp + 0.5) != q_round and slot < n_slots:   # QueryAdjust
            for j in range(npass):
                ahead[na] = passed[j]
                na += 1
            npass = 0
            command = pf[6]
            q_round = int(math.floor(qfp + 0.5))
            n_slots = 1 << q_round
            slot = 0
        elif slot >= n_slots:                        # round over
            if dual and replies == 0:
                target_b = 1 - target_b
            replies = 0
            na = npass = 0
            slot = n_slots = 0
            if pf[8] > 0.0:                          # the reader switches port here
                break
    si[0], si[1], si[2], si[3], si[4] = slot, n_slots, q_round, na, npass
    si[5], si[6], si[7], si[8] = ui, replies, target_b, n_out
    sf[0], sf[1], sf[2], sf[3] = t, qfp, command, query_time
    return status


@jit
def gen2_run_rows(rows: np.ndarray, flag: np.ndarray, flag_set: np.ndarray,
                  ahead: np.ndarray, passed: np.ndarray, pw: np.ndarray, u: np.ndarray,
                  out_tags: np.ndarray, out_times: np.ndarray, slots: np.ndarray,
                  si: np.ndarray, sf: np.ndarray, pf: np.ndarray, s1: bool, dual: bool,
                  start_before_s: np.ndarray, end_by_s: np.ndarray, status: np.ndarray
                  ) -> None:
    """``gen2_run`` of the inventories in rows rows (K,) of a ``sim.radio.gen2.MacRows``
    (state arrays (B, ...), row r's powered tags pw[r, :si[r, 9]], its uniforms
    u[r, :si[r, 10]]), the k-th one's reads into out_tags[k], out_times[k] (from
    si[r, 8] on), up to start_before_s[k], end_by_s[k] [s]; status (K,) gets each
    ``gen2_run``'s answer."""
    for k in range(rows.shape[0]):
        r = rows[k]
        status[k] = gen2_run(flag[r], flag_set[r], ahead[r], passed[r], pw[r, :si[r, 9]],
                             u[r, :si[r, 10]], out_tags[k], out_times[k], slots[r], si[r],
                             sf[r], pf, s1, dual, start_before_s[k], end_by_s[k])


@jit
def gen2_ports_rows(rows: np.ndarray, flag: np.ndarray, flag_set: np.ndarray,
                    ahead: np.ndarray, passed: np.ndarray, pw: np.ndarray, u: np.ndarray,
                    out_tags: np.ndarray, out_times: np.ndarray, out_port: np.ndarray,
                    slots: np.ndarray, si: np.ndarray, sf: np.ndarray, pf: np.ndarray,
                    s1: bool, s0: bool, dual: bool, interval: np.ndarray, upd_s: float,
                    end_by_s: np.ndarray, port_k: np.ndarray, seg_port: np.ndarray,
                    port_tb: np.ndarray, port_qfp: np.ndarray, pw_ports: np.ndarray,
                    pw_n: np.ndarray, counts: np.ndarray, todo: np.ndarray,
                    status: np.ndarray) -> None:
    """A reader that switches antenna port whenever its MAC ends a round
    (``sim.radio.reader.Reader``, ``port_switch`` "round_end", no dead antennas, S0 or S1):
    the inventories in rows rows (K,) of a ``sim.radio.gen2.MacRows`` (``gen2_run_rows``'
    arrays) walked round after round, each on the port in use, through the rest of the
    field-refresh interval interval[k] (of upd_s [s]) or to end_by_s[k] [s]; the k-th one's
    reads into out_tags[k], out_times[k] and their port into out_port[k] (from si[r, 8] on).

    At a round's end (``Reader._next_port``): the port's dual target and Qfp are kept in
    port_tb[k, p], port_qfp[k, p], the next port of the P takes over with its own, the carrier
    goes off (the round ends, S0 flags fall back to A); then, if the round powered no tag
    and no port's field of the interval powers any, the clock skips to the interval's end,
    else the next port's tags (pw_ports[k, p, :pw_n[k, p]], ascending) are powered
    (``Reader._enter_segment``). port_k (K,) the port in use and seg_port (K,) the port whose
    tags are powered, both in and out; counts (K, 3) += segments entered, tags powered in
    them, port switches. Only the k in todo are walked; status[k]: 0 done (its end reached,
    or the interval's end), else ``gen2_run``'s answer (top up and call again with it in
    todo)."""
    P = pw_n.shape[1]
    for kk in range(todo.shape[0]):
        k = todo[kk]
        r = rows[k]
        st = 0
        stop = (interval[k] + 1) * upd_s
        e = end_by_s[k]
        while True:
            t = sf[r, 0]
            if not t < e or math.floor(t / upd_s + 1e-12) != interval[k]:
                break
            n0 = si[r, 8]
            st = gen2_run(flag[r], flag_set[r], ahead[r], passed[r], pw[r, :si[r, 9]],
                          u[r, :si[r, 10]], out_tags[k], out_times[k], slots[r], si[r],
                          sf[r], pf, s1, dual, stop, e)
            for j in range(n0, si[r, 8]):
                out_port[k, j] = seg_port[k]
            if st != 0:
                break
            if si[r, 1] == 0:                        # the round is over: the next port
                was = si[r, 9]
                if P > 1:
                    p = port_k[k]
                    port_tb[k, p] = si[r, 7]
                    port_qfp[k, p] = sf[r, 1]
                    p = (p + 1) % P
                    port_k[k] = p
                    si[r, 7] = port_tb[k, p]
                    sf[r, 1] = port_qfp[k, p]
                    counts[k, 2] += 1
                    si[r, 0] = 0                         # the carrier off: the round ends
                    si[r, 1] = 0
                    si[r, 3] = 0
                    si[r, 4] = 0
                    if s0:
                        flag[r, :] = False
                skip = was == 0
                if skip:
                    for q in range(P):
                        if pw_n[k, q] > 0:
                            skip = False
                if skip:                                 # nothing to read until the fields change
                    sf[r, 0] = (math.floor(sf[r, 0] / upd_s + 1e-12) + 1) * upd_s
                elif P > 1 and sf[r, 0] < e \
                        and math.floor(sf[r, 0] / upd_s + 1e-12) == interval[k]:
                    # (else the caller enters the segment its next walk starts in)
                    p = port_k[k]
                    n = pw_n[k, p]
                    for j in range(n):
                        pw[r, j] = pw_ports[k, p, j]
                    si[r, 9] = n
                    seg_port[k] = p
                    counts[k, 0] += 1
                    counts[k, 1] += n
                continue
            t = sf[r, 0]
            if t < stop and t < e:                       # the next slot would end after the end
                break
        status[k] = st


@jit
def csr_gather(order: np.ndarray, first: np.ndarray, n_of: np.ndarray, tg: np.ndarray,
               base: int) -> tuple[np.ndarray, np.ndarray]:
    """The reflection paths of reads of tags tg (R,): (read row (P,) = base + the read's
    index, path index (P,) into the segment's paths), paths grouped by tag as
    ``Reader._csr_of`` gives them (stable order, first position and count per tag)."""
    tot = 0
    for i in range(tg.shape[0]):
        tot += n_of[tg[i]]
    rows = np.empty(tot, np.int64)
    pair = np.empty(tot, np.int64)
    j = 0
    for i in range(tg.shape[0]):
        f = first[tg[i]]
        for m in range(n_of[tg[i]]):
            rows[j] = base + i
            pair[j] = order[f + m]
            j += 1
    return rows, pair


@jit
def report_values(h: np.ndarray, noise: np.ndarray, flip_u: np.ndarray, loss_u: np.ndarray,
                  rssi_n: np.ndarray, ant_off: np.ndarray, tag_off: np.ndarray,
                  col: np.ndarray, fwd_db: np.ndarray, rssi_db: np.ndarray,
                  pr: np.ndarray, levels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What ``ReaderBatch._report`` reports of N reads from the channel h (N,) complex, the
    draws (standard normal noise, uniform flip_u and loss_u, standard normal rssi_n, each
    (N,)), each read's antenna and tag phase offsets ant_off, tag_off (N,) [rad] and its
    antenna column col (N,) int: (ok (N,) bool, quantised phase (N,) [rad], rssi (N,) [dBm]).
    fwd_db, rssi_db (A,): per antenna column, the forward power constant and the round-trip
    RSSI constant [dBm] (each port's power and gain, ``Reader._fwd_db``, ``Reader._rssi_db``).
    pr = [tag sensitivity, reader sensitivity, phase noise std, pi flip probability, read
    loss probability, rssi noise std, rssi step, receiver noise floor (NaN: none)] (dBm, rad,
    dB); with a noise floor each read's phase noise std grows with 1 / SNR of its RSSI. The
    numpy path's operations in its order (``ReaderBatch._report_numpy``)."""
    N = h.shape[0]
    ok = np.empty(N, np.bool_)
    phase_q = np.empty(N)
    rssi = np.empty(N)
    two_pi = 2 * np.pi
    floor = pr[7]
    thermal = not np.isnan(floor)
    for i in range(N):
        amp_db = 20 * np.log10(max(abs(h[i]), 1e-30))
        p_tag = fwd_db[col[i]] + amp_db
        r = rssi_db[col[i]] + 2 * amp_db
        good = (p_tag >= pr[0]) and (r >= pr[1])
        sigma = pr[2]
        if thermal:  # thermal phase noise of a weak echo
            snr = 10.0 ** ((r - floor) / 10.0)
            sigma = math.sqrt(pr[2] ** 2 + 0.5 / max(snr, 1e-3))
        flip = flip_u[i] < pr[3]
        lost = loss_u[i] < pr[4]
        r = r + rssi_n[i] * pr[5]
        ok[i] = good and not lost
        hh = h[i] * h[i]
        phase = (-math.atan2(hh.imag, hh.real) + ant_off[i] + tag_off[i]
                 + noise[i] * sigma + (np.pi if flip else 0.0))
        q = np.rint((phase % two_pi) / two_pi * levels) % levels
        phase_q[i] = q * (two_pi / levels)
        if pr[6] > 0:
            r = np.rint(r / pr[6]) * pr[6]
        rssi[i] = r
    return ok, phase_q, rssi


@helper
def _grow(a: np.ndarray, n: int) -> np.ndarray:
    """``a`` with room for at least n + 1 entries (doubled when full)."""
    if n < a.shape[0]:
        return a
    b = np.empty(2 * a.shape[0] + 16, a.dtype)
    b[: a.shape[0]] = a
    return b


@jit
def segment_hits(p0: np.ndarray, p1: np.ndarray, inv_seg: np.ndarray, length: np.ndarray,
                 t_lo: np.ndarray, t_hi: np.ndarray, blocked: np.ndarray, origin: np.ndarray,
                 cell_m: float, shape: np.ndarray, cell_start: np.ndarray,
                 cell_boxes: np.ndarray, large: np.ndarray, center: np.ndarray,
                 half: np.ndarray, aligned: np.ndarray, bmin: np.ndarray, bmax: np.ndarray,
                 opaque: np.ndarray, box_mat: np.ndarray, log_min_T: np.ndarray,
                 root_tab: np.ndarray, f_idx: np.ndarray, k0: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The boxes segments p0 → p1 (S, 3) [m] cross, by a walk through the cells of
    ``sim.radio.scene.VoxelGrid`` (origin (3,), cell_m, shape (3,), CSR cell_start /
    cell_boxes, large boxes tested always), each box tested once per segment.

    A segment already blocked (blocked (S,), updated in place) is skipped; crossing an
    opaque box (opaque (B,)) blocks it and ends its walk (its transmission is 0 whatever
    else it crosses). Returns (segment, box, chord [m]) of the crossings of transmissive
    axis-aligned boxes by the segments left open, and the (segment, box) pairs of rotated
    boxes whose world AABB the segment's overlaps (for the numpy narrow phase). The test is
    `segment_transmission`'s, operation for operation (inv_seg, length, t_lo, t_hi from it).

    log_min_T (S,): a segment whose product of slab transmission magnitudes (normal
    incidence, over the chords crossed so far) falls below exp(log_min_T[s]) is marked
    blocked too and its walk ended (-inf: never); every |T| <= 1, so the whole product is
    below it as well. root_tab (F, M) sqrt of the permittivity per frequency and material,
    f_idx (S,) a segment's row of it, k0 (S,) its wavenumber [rad/m], box_mat (B,).
    """
    S = p0.shape[0]
    B = center.shape[0]
    nx, ny, nz = shape[0], shape[1], shape[2]
    n_large = large.shape[0]
    stamp = np.full(B, -1, np.int64)
    h_seg = np.empty(1024, np.int64)
    h_box = np.empty(1024, np.int64)
    h_chord = np.empty(1024)
    r_seg = np.empty(16, np.int64)
    r_box = np.empty(16, np.int64)
    nh = 0
    nr = 0
    cur = np.empty(3, np.int64)
    step = np.empty(3, np.int64)
    td = np.empty(3)
    tm = np.empty(3)
    for s in range(S):
        if blocked[s]:
            continue
        smin0, smax0 = min(p0[s, 0], p1[s, 0]), max(p0[s, 0], p1[s, 0])
        smin1, smax1 = min(p0[s, 1], p1[s, 1]), max(p0[s, 1], p1[s, 1])
        smin2, smax2 = min(p0[s, 2], p1[s, 2]), max(p0[s, 2], p1[s, 2])
        n_cells = 1
        for a in range(3):
            x0 = (p0[s, a] - origin[a]) / cell_m
            x1 = (p1[s, a] - origin[a]) / cell_m
            i0 = int(math.floor(x0))
            cur[a] = i0
            n_cells += abs(int(math.floor(x1)) - i0)
            d = x1 - x0
            step[a] = 1 if d > 0 else -1
            if d != 0:
                td[a] = abs(1.0 / d)
                tm[a] = ((i0 + 1 - x0) if d > 0 else (x0 - i0)) * td[a]
            else:
                td[a] = np.inf
                tm[a] = np.inf
        done = False
        cut = log_min_T[s]
        acc = 0.0                          # log |T| of the crossings so far
        k = -n_large                       # the large boxes first, then the walk's cells
        cell = 0
        lo_k, hi_k = 0, 0
        while not done:
            if k < 0:
                b = large[k + n_large]
                k += 1
            else:
                if lo_k >= hi_k:           # the next cell of the walk
                    if cell >= n_cells:
                        break
                    ix, iy, iz = cur[0], cur[1], cur[2]
                    if 0 <= ix < nx and 0 <= iy < ny and 0 <= iz < nz:
                        f = (ix * ny + iy) * nz + iz
                        lo_k, hi_k = cell_start[f], cell_start[f + 1]
                    cell += 1
                    a = 0
                    if tm[1] < tm[a]:
                        a = 1
                    if tm[2] < tm[a]:
                        a = 2
                    cur[a] += step[a]
                    tm[a] += td[a]
                    continue
                b = cell_boxes[lo_k]
                lo_k += 1
            if stamp[b] == s:
                continue
            stamp[b] = s
            if not (smin0 <= bmax[b, 0] and smax0 >= bmin[b, 0] and smin1 <= bmax[b, 1]
                    and smax1 >= bmin[b, 1] and smin2 <= bmax[b, 2] and smax2 >= bmin[b, 2]):
                continue
            if not aligned[b]:
                r_seg = _grow(r_seg, nr)
                r_box = _grow(r_box, nr)
                r_seg[nr] = s
                r_box[nr] = b
                nr += 1
                continue
            tmin = -np.inf
            tmax = np.inf
            for a in range(3):
                q0 = p0[s, a] - center[b, a]
                ta = (-half[b, a] - q0) * inv_seg[s, a]
                tb = (half[b, a] - q0) * inv_seg[s, a]
                lo = min(ta, tb)
                hi = max(ta, tb)
                tmin = lo if a == 0 else max(tmin, lo)
                tmax = hi if a == 0 else min(tmax, hi)
            enter = max(tmin, t_lo[s])
            leave = min(tmax, t_hi[s])
            if leave > enter:
                if opaque[b]:
                    blocked[s] = True
                    done = True
                else:
                    h_seg = _grow(h_seg, nh)
                    h_box = _grow(h_box, nh)
                    h_chord = _grow(h_chord, nh)
                    h_seg[nh] = s
                    h_box[nh] = b
                    chord = (leave - enter) * length[s]
                    h_chord[nh] = chord
                    nh += 1
                    if cut > -np.inf:      # |T| of the slab, `sim.radio.materials.slab`'s
                        root = root_tab[f_idx[s], box_mat[b]]
                        r = (1.0 - root) / (1.0 + root)
                        delta = k0[s] * chord * root
                        if delta.imag > 0:
                            delta = -delta
                        e1 = np.exp(-1j * delta)
                        rr = r * r
                        acc += (math.log(abs(1.0 - rr)) + math.log(abs(e1))
                                - math.log(abs(1.0 - rr * e1 * e1)))
                        if acc < cut:
                            blocked[s] = True
                            done = True
    keep = np.empty(nh, np.bool_)
    for i in range(nh):
        keep[i] = not blocked[h_seg[i]]
    return h_seg[:nh][keep], h_box[:nh][keep], h_chord[:nh][keep], r_seg[:nr], r_box[:nr]


#: |x| below which `_sincos_into` holds its accuracy (its reduction by π/2 exact)
SINCOS_MAX_ARG = 1e5
# π/2 in three parts (the first two of 33 bits: q·part exact for |q| < 2^20), fdlibm's
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_2T = 2.02226624879595063154e-21
_TWO_OVER_PI = 0.63661977236758134308
# minimax polynomials of sin and cos on [-π/4, π/4] (fdlibm's __kernel_sin, __kernel_cos)
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, \
    -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, \
    1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, \
    2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, \
    -1.13596475577881948265e-11


@helper
def _sincos_into(x: np.ndarray, c_out: np.ndarray, s_out: np.ndarray, n: int) -> None:
    """cos and sin of x[:n] into c_out[:n], s_out[:n]: reduced by π/2 (three-part π/2,
    exact for |x| < ``SINCOS_MAX_ARG``), then the polynomials on [-π/4, π/4] and the
    quadrant's signs; branch-free, so the loop runs in SIMD lanes (libm's calls do not).
    Within 2.3e-16 of libm's values (``tests/sim/test_radio_kernels.py``)."""
    for k in range(n):
        xx = x[k]
        qf = np.rint(xx * _TWO_OVER_PI)
        r = ((xx - qf * _PIO2_1) - qf * _PIO2_2) - qf * _PIO2_2T
        z = r * r
        sn = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
        cs = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5
                                                                             + z * _C6)))))
        m = int(qf) & 3
        swap = (m & 1) == 1
        sv = cs if swap else sn
        cv = sn if swap else cs
        if m == 1 or m == 2:
            cv = -cv
        if m >= 2:
            sv = -sv
        c_out[k] = cv
        s_out[k] = sv


@jit
def sincos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cos x, sin x) of x (N,) by `_sincos_into` (|x| < ``SINCOS_MAX_ARG``), for tests."""
    c = np.empty(x.shape[0])
    s = np.empty(x.shape[0])
    _sincos_into(x, c, s, x.shape[0])
    return c, s


@jit
def diffuse_terms(a_pos: np.ndarray, R: np.ndarray, t_pos: np.ndarray, t_axis: np.ndarray,
                  lam: np.ndarray, S: np.ndarray, S_phase: np.ndarray, first: np.ndarray,
                  count: np.ndarray, prm: np.ndarray, slot: np.ndarray, l_row: np.ndarray,
                  l_tag: np.ndarray, legs: np.ndarray, state: np.ndarray) -> np.ndarray:
    """``sim.radio.channel.Channel._diffuse`` of N links, link i over its own scatterers
    S[first[i]:first[i] + count[i]] (positions (J, 3) [m], phases (J,) [rad]): (N,) complex.
    a_pos, t_pos, t_axis (N, 3), R (N, 3, 3) R_world_antenna, lam (N,) [m]. prm = [patch
    peak gain (linear), cos^q exponent q, back-lobe floor (linear), polarisation's imaginary
    y weight (∓ 1/axial ratio), tag dipole amplitude sqrt(G_tag), sqrt(RCS [m^2]), and
    optionally 1: the phases' sines and cosines by `_sincos_into` (a link's in one SIMD
    pass; within 2.3e-16 of libm's) or 0 (absent): libm's]. Each link's terms summed in
    scatterer order.

    The numpy path's term, rearranged (equal to rounding, ~1e-12 of the sum): with p the
    patch's field vector, e = (p - (p·k1) k1) / |p - (p·k1) k1| the field transverse to the
    incident direction k1 and t = a (u - (u·k2) k2) the tag's dipole vector (transverse to
    k2, so the field's projection transverse to k2 drops out of t·e): t·e = a ((u·p) -
    (u·k2)(k2·p) - (p·k1)((u·k1) - (u·k2)(k2·k1))) / |e|, |e|² = |p|² - |p·k1|² (p's
    terms per link); sqrt(G) = sqrt(g0)·max(c^(q/2), sqrt(back)). Where |e|² < 1e-6 |p|²
    (a nearly linear patch seen along its polarisation) e is formed as the numpy path
    forms it. A link with the previous link's antenna pose and scatterers (e.g. the
    candidate tags of one powered-set evaluation) reuses its antenna-to-scatterer legs
    (the same values).

    The scatterer-to-tag legs, kept across calls (``sim.radio.channel.TagLegTable``): link
    i's tag is (l_row[i], l_tag[i]) (l_row empty: no table), whose count[i] legs (d2, 1/d2,
    k2 (3), u·k2, cos(π/2 u·k2), sin²) are rows slot[l_row[i], l_tag[i]] on of legs (L, 8);
    a tag without rows (slot -1) gets them at state[0] (rows in use, moved on), computed as
    without the table, or, when fewer than count[i] rows are left, is computed without them
    and state[1] set to 1 (the table is full). The same values either way."""
    N = a_pos.shape[0]
    out = np.zeros(N, np.complex128)
    j_max = 0
    for i in range(N):
        j_max = max(j_max, count[i])
    # the previous link's antenna legs per scatterer: d1, 1/d1, k1 (3), sqrt(gain), p·k1 (2)
    leg = np.empty((j_max, 8))
    # per scatterer of a link: the term's amplitude (real, imaginary), phase, its cosine, sine
    w_ar, w_ai, w_ph = np.empty(j_max), np.empty(j_max), np.empty(j_max)
    w_c, w_s = np.empty(j_max), np.empty(j_max)
    prev = -1
    g0, q, back, wy, tag_amp, sq_rcs = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5]
    poly = prm.shape[0] > 6 and prm[6] != 0.0
    sg0 = math.sqrt(g0)
    sg_back = math.sqrt(g0 * back)
    s_back = math.sqrt(back)
    qh = 0.5 * q
    four_pi_15 = (4 * np.pi) ** 1.5
    two_pi = 2 * np.pi
    half_pi = 0.5 * np.pi
    for i in range(N):
        ax, ay, az = a_pos[i, 0], a_pos[i, 1], a_pos[i, 2]
        tx, ty, tz = t_pos[i, 0], t_pos[i, 1], t_pos[i, 2]
        ux, uy, uz = t_axis[i, 0], t_axis[i, 1], t_axis[i, 2]
        bx, by, bz = R[i, 0, 2], R[i, 1, 2], R[i, 2, 2]
        # the patch's unprojected field vector p = x + j wy y (antenna x and y axes)
        pr0, pr1, pr2 = R[i, 0, 0], R[i, 1, 0], R[i, 2, 0]
        pi0, pi1, pi2 = wy * R[i, 0, 1], wy * R[i, 1, 1], wy * R[i, 2, 1]
        p2 = pr0 * pr0 + pr1 * pr1 + pr2 * pr2 + pi0 * pi0 + pi1 * pi1 + pi2 * pi2
        upr = ux * pr0 + uy * pr1 + uz * pr2
        upi = ux * pi0 + uy * pi1 + uz * pi2
        lm = lam[i]
        amp0 = lm * sq_rcs * tag_amp / four_pi_15
        wave = -two_pi / lm
        same = prev >= 0 and first[i] == first[prev] and count[i] == count[prev]
        if same:
            for u in range(3):
                if a_pos[i, u] != a_pos[prev, u]:
                    same = False
                for w in range(3):
                    if R[i, u, w] != R[prev, u, w]:
                        same = False
        prev = i
        # this tag's scatterer legs: read (kept), computed and kept (fill), or computed
        base = -1
        fill = False
        if l_row.size and count[i] > 0:
            base = slot[l_row[i], l_tag[i]]
            if base < 0:
                if state[0] + count[i] <= legs.shape[0]:
                    base = state[0]
                    state[0] += count[i]
                    slot[l_row[i], l_tag[i]] = base
                    fill = True
                else:
                    state[1] = 1
        kept = base >= 0 and not fill
        acc_r = 0.0
        acc_i = 0.0
        ph_max = 0.0
        f0 = first[i]
        for jj in range(count[i]):
            j = f0 + jj
            sx, sy, sz = S[j, 0], S[j, 1], S[j, 2]
            if same:
                d1, i1 = leg[jj, 0], leg[jj, 1]
                k1x, k1y, k1z = leg[jj, 2], leg[jj, 3], leg[jj, 4]
                sg, pkr, pki = leg[jj, 5], leg[jj, 6], leg[jj, 7]
            else:
                vx, vy, vz = sx - ax, sy - ay, sz - az
                d1 = math.sqrt(vx * vx + vy * vy + vz * vz)
                i1 = 1.0 / max(d1, 1e-12)
                k1x, k1y, k1z = vx * i1, vy * i1, vz * i1
                c = min(max(k1x * bx + k1y * by + k1z * bz, 0.0), 1.0)
                sg = sg0 * max(c ** qh, s_back) if c > 0.0 else sg_back   # sqrt of the gain
                pkr = pr0 * k1x + pr1 * k1y + pr2 * k1z
                pki = pi0 * k1x + pi1 * k1y + pi2 * k1z
                leg[jj, 0], leg[jj, 1] = d1, i1
                leg[jj, 2], leg[jj, 3], leg[jj, 4] = k1x, k1y, k1z
                leg[jj, 5], leg[jj, 6], leg[jj, 7] = sg, pkr, pki
            if kept:
                b = base + jj
                d2, i2 = legs[b, 0], legs[b, 1]
                k2x, k2y, k2z = legs[b, 2], legs[b, 3], legs[b, 4]
                cos_t, cos_h, sin2 = legs[b, 5], legs[b, 6], legs[b, 7]
            else:
                wx, wy2, wz = tx - sx, ty - sy, tz - sz
                d2 = math.sqrt(wx * wx + wy2 * wy2 + wz * wz)
                i2 = 1.0 / max(d2, 1e-12)
                k2x, k2y, k2z = wx * i2, wy2 * i2, wz * i2
                cos_t = ux * k2x + uy * k2y + uz * k2z
                cos_h = math.cos(half_pi * cos_t)
                sin2 = max(1.0 - cos_t * cos_t, 1e-12)
                if fill:
                    b = base + jj
                    legs[b, 0], legs[b, 1] = d2, i2
                    legs[b, 2], legs[b, 3], legs[b, 4] = k2x, k2y, k2z
                    legs[b, 5], legs[b, 6], legs[b, 7] = cos_t, cos_h, sin2
            e2 = p2 - pkr * pkr - pki * pki
            if e2 >= 1e-6 * p2:
                vk1 = (ux * k1x + uy * k1y + uz * k1z) \
                    - cos_t * (k2x * k1x + k2y * k1y + k2z * k1z)
                cr = (upr - cos_t * (k2x * pr0 + k2y * pr1 + k2z * pr2)) - pkr * vk1
                ci = (upi - cos_t * (k2x * pi0 + k2y * pi1 + k2z * pi2)) - pki * vk1
                inv_e = 1.0 / math.sqrt(e2)
            else:  # the numpy path's projections
                er0, er1, er2 = pr0 - pkr * k1x, pr1 - pkr * k1y, pr2 - pkr * k1z
                ei0, ei1, ei2 = pi0 - pki * k1x, pi1 - pki * k1y, pi2 - pki * k1z
                inv_e = 1.0 / max(math.sqrt(er0 * er0 + ei0 * ei0 + er1 * er1 + ei1 * ei1
                                            + er2 * er2 + ei2 * ei2), 1e-12)
                ekr = (er0 * k2x + er1 * k2y + er2 * k2z)
                eki = (ei0 * k2x + ei1 * k2y + ei2 * k2z)
                er0, er1, er2 = er0 - ekr * k2x, er1 - ekr * k2y, er2 - ekr * k2z
                ei0, ei1, ei2 = ei0 - eki * k2x, ei1 - eki * k2y, ei2 - eki * k2z
                vtx, vty, vtz = ux - cos_t * k2x, uy - cos_t * k2y, uz - cos_t * k2z
                cr = vtx * er0 + vty * er1 + vtz * er2
                ci = vtx * ei0 + vty * ei1 + vtz * ei2
            amp = sg * amp0 * i1 * i2 * cos_h * inv_e / sin2
            ph = wave * (d1 + d2) + S_phase[j]
            w_ph[jj] = ph
            w_ar[jj], w_ai[jj] = amp * cr, amp * ci
            ph_max = max(ph_max, abs(ph))
        nj = count[i]
        if poly and ph_max < SINCOS_MAX_ARG:   # the phases' sines and cosines in one pass
            _sincos_into(w_ph, w_c, w_s, nj)
        else:
            for jj in range(nj):
                w_c[jj], w_s[jj] = math.cos(w_ph[jj]), math.sin(w_ph[jj])
        for jj in range(nj):   # in scatterer order
            cp, sp = w_c[jj], w_s[jj]
            ar, ai = w_ar[jj], w_ai[jj]
            acc_r += ar * cp - ai * sp
            acc_i += ar * sp + ai * cp
        out[i] = complex(acc_r, acc_i)
    return out


@helper
def _patch_field(R: np.ndarray, i: int, wy: float, kx: float, ky: float, kz: float
                 ) -> tuple[float, float, float, float, float, float]:
    """The patch's unit complex field toward unit (kx, ky, kz) of link i's antenna frame R[i]
    (``sim.radio.antenna.patch_polarisation``: x + j·wy·y projected transverse to k, then
    normalised): (real x, y, z, imaginary x, y, z)."""
    pr0, pr1, pr2 = R[i, 0, 0], R[i, 1, 0], R[i, 2, 0]
    pi0, pi1, pi2 = wy * R[i, 0, 1], wy * R[i, 1, 1], wy * R[i, 2, 1]
    pkr = pr0 * kx + pr1 * ky + pr2 * kz
    pki = pi0 * kx + pi1 * ky + pi2 * kz
    er0, er1, er2 = pr0 - pkr * kx, pr1 - pkr * ky, pr2 - pkr * kz
    ei0, ei1, ei2 = pi0 - pki * kx, pi1 - pki * ky, pi2 - pki * kz
    nrm = max(math.sqrt(er0 * er0 + ei0 * ei0 + er1 * er1 + ei1 * ei1
                        + er2 * er2 + ei2 * ei2), 1e-12)
    return er0 / nrm, er1 / nrm, er2 / nrm, ei0 / nrm, ei1 / nrm, ei2 / nrm


@jit
def los_terms(a_pos: np.ndarray, R: np.ndarray, t_pos: np.ndarray, t_axis: np.ndarray,
              lam: np.ndarray, los_T: np.ndarray, prm: np.ndarray, astig_m: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """``sim.radio.channel.Channel.forward``'s line-of-sight term of N links (its ``_term``
    along the direct path, times the path's transmission los_T (N,) complex): (h_los (N,)
    complex, distance (N,) [m]). a_pos, t_pos, t_axis (N, 3), R (N, 3, 3) R_world_antenna,
    lam (N,) [m]; prm as ``diffuse_terms``' (from its sixth entry on unused); astig_m: the
    phase centre's astigmatism [m] (0: none). The numpy path's operations, complex ones in real
    and imaginary parts."""
    N = a_pos.shape[0]
    h = np.empty(N, np.complex128)
    dist = np.empty(N)
    g0, q, back, wy, tag_amp = prm[0], prm[1], prm[2], prm[3], prm[4]
    two_pi = 2 * np.pi
    four_pi = 4 * np.pi
    half_pi = 0.5 * np.pi
    for i in range(N):
        vx = t_pos[i, 0] - a_pos[i, 0]
        vy = t_pos[i, 1] - a_pos[i, 1]
        vz = t_pos[i, 2] - a_pos[i, 2]
        d = math.sqrt(vx * vx + vy * vy + vz * vz)
        dist[i] = d
        n = max(d, 1e-12)
        kx, ky, kz = vx / n, vy / n, vz / n
        c = min(max(kx * R[i, 0, 2] + ky * R[i, 1, 2] + kz * R[i, 2, 2], 0.0), 1.0)
        g = g0 * (max(c ** q, back) if c > 0.0 else back)   # 0^q = 0 (q > 0)
        er0, er1, er2, ei0, ei1, ei2 = _patch_field(R, i, wy, kx, ky, kz)
        ux, uy, uz = t_axis[i, 0], t_axis[i, 1], t_axis[i, 2]
        cos_t = ux * kx + uy * ky + uz * kz
        sin2 = max(1.0 - cos_t ** 2, 1e-12)
        amp_t = tag_amp * math.cos(half_pi * cos_t) / sin2
        vtx = (ux - cos_t * kx) * amp_t
        vty = (uy - cos_t * ky) * amp_t
        vtz = (uz - cos_t * kz) * amp_t
        cr = vtx * er0 + vty * er1 + vtz * er2
        ci = vtx * ei0 + vty * ei1 + vtz * ei2
        path = d
        if astig_m != 0.0:  # sin²θ·cos 2φ = (k·x)² − (k·y)² in the antenna frame
            cx = kx * R[i, 0, 0] + ky * R[i, 1, 0] + kz * R[i, 2, 0]
            cy = kx * R[i, 0, 1] + ky * R[i, 1, 1] + kz * R[i, 2, 1]
            path = d + astig_m * (cx * cx - cy * cy)
        s = math.sqrt(g)
        lm = lam[i]
        ar = s * cr * lm / (four_pi * d)
        ai = s * ci * lm / (four_pi * d)
        ph = -two_pi * path / lm
        cp, sp = math.cos(ph), math.sin(ph)
        hr, hi = ar * cp - ai * sp, ar * sp + ai * cp
        tr, ti = los_T[i].real, los_T[i].imag
        h[i] = complex(hr * tr - hi * ti, hr * ti + hi * tr)
    return h, dist


@jit
def coupled_terms(a_pos: np.ndarray, R: np.ndarray, t_pos: np.ndarray, t_axis: np.ndarray,
                  lam: np.ndarray, link_tag: np.ndarray, c_pos: np.ndarray,
                  c_axis: np.ndarray, c_start: np.ndarray, c_nbr: np.ndarray,
                  prm: np.ndarray, min_d_frac: float) -> np.ndarray:
    """``sim.radio.channel.Channel._coupled``: the tag-to-tag coupling term (N,) complex of
    N links, each summed over the neighbours of its tag link_tag[i] (-1: none) in the CSR
    lists c_start (M + 1,) / c_nbr (P,) of the population at c_pos, c_axis (M, 3) [m, unit];
    a_pos, t_pos, t_axis (N, 3), R (N, 3, 3), lam (N,) [m]; prm as ``diffuse_terms``' (its
    first five entries); a neighbour's distance to the link's tag floored at min_d_frac·λ.
    The numpy path's operations, complex ones in real and imaginary parts, each link's
    neighbours summed in list order."""
    N = a_pos.shape[0]
    out = np.zeros(N, np.complex128)
    g0, q, back, wy, tag_amp = prm[0], prm[1], prm[2], prm[3], prm[4]
    two_pi = 2 * np.pi
    half_pi = 0.5 * np.pi
    four_pi_sq = (4 * np.pi) ** 2
    for i in range(N):
        g = link_tag[i]
        if g < 0:
            continue
        j0, j1 = c_start[g], c_start[g + 1]
        if j1 <= j0:
            continue
        lm = lam[i]
        d_floor = min_d_frac * lm
        b0, b1, b2 = R[i, 0, 2], R[i, 1, 2], R[i, 2, 2]
        ax, ay, az = a_pos[i, 0], a_pos[i, 1], a_pos[i, 2]
        tx, ty, tz = t_pos[i, 0], t_pos[i, 1], t_pos[i, 2]
        ux, uy, uz = t_axis[i, 0], t_axis[i, 1], t_axis[i, 2]
        acc_r = 0.0
        acc_i = 0.0
        for jj in range(j0, j1):
            j = c_nbr[jj]
            px, py, pz = c_pos[j, 0], c_pos[j, 1], c_pos[j, 2]
            vx, vy, vz = px - ax, py - ay, pz - az
            d1 = math.sqrt(vx * vx + vy * vy + vz * vz)
            n1 = max(d1, 1e-12)
            k1x, k1y, k1z = vx / n1, vy / n1, vz / n1
            wx, wy_, wz = tx - px, ty - py, tz - pz
            d2 = math.sqrt(wx * wx + wy_ * wy_ + wz * wz)
            n2 = max(d2, 1e-12)
            k2x, k2y, k2z = wx / n2, wy_ / n2, wz / n2
            d2 = max(d2, d_floor)
            c = min(max(k1x * b0 + k1y * b1 + k1z * b2, 0.0), 1.0)
            gain = g0 * (max(c ** q, back) if c > 0.0 else back)   # 0^q = 0 (q > 0)
            er0, er1, er2, ei0, ei1, ei2 = _patch_field(R, i, wy, k1x, k1y, k1z)
            qx, qy, qz = c_axis[j, 0], c_axis[j, 1], c_axis[j, 2]
            ct = qx * k1x + qy * k1y + qz * k1z      # the neighbour seen from the antenna
            a1 = tag_amp * math.cos(half_pi * ct) / max(1.0 - ct ** 2, 1e-12)
            v1x, v1y, v1z = (qx - ct * k1x) * a1, (qy - ct * k1y) * a1, (qz - ct * k1z) * a1
            ct = qx * k2x + qy * k2y + qz * k2z      # the neighbour seen from the tag
            a2 = tag_amp * math.cos(half_pi * ct) / max(1.0 - ct ** 2, 1e-12)
            v2x, v2y, v2z = (qx - ct * k2x) * a2, (qy - ct * k2y) * a2, (qz - ct * k2z) * a2
            ct = ux * k2x + uy * k2y + uz * k2z      # the link's tag seen from the neighbour
            at = tag_amp * math.cos(half_pi * ct) / max(1.0 - ct ** 2, 1e-12)
            tvx, tvy, tvz = (ux - ct * k2x) * at, (uy - ct * k2y) * at, (uz - ct * k2z) * at
            cr = v1x * er0 + v1y * er1 + v1z * er2
            ci = v1x * ei0 + v1y * ei1 + v1z * ei2
            tt = tvx * v2x + tvy * v2y + tvz * v2z
            s = math.sqrt(gain) * tt * lm * lm / (four_pi_sq * d1 * d2)
            ar, ai = s * cr, s * ci
            ph = -two_pi * (d1 + d2) / lm
            cp, sp = math.cos(ph), math.sin(ph)
            acc_r += ar * cp - ai * sp
            acc_i += ar * sp + ai * cp
        out[i] = complex(acc_r, acc_i)
    return out
