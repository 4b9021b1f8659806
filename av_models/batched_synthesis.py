"""Modal synthesis of many objects at once in torch, on CPU or CUDA.

The generator (``synth``, NumPy) prepares each sounding object's :class:`synth.sound.audio.ModalTerms` -- its
poles, per-impact complex amplitudes and contact pulses, with the modal model, the contact points and the
acoustic transfer already applied -- and synthesizes them one object at a time
(:func:`synth.sound.audio.synthesize_terms`).  :func:`synthesize_terms_batch` evaluates the same sums for a
whole batch in one call: the same block recursion (a block of ``block_size`` samples is ``powers @ state``,
the state advanced by ``z^block`` and fed each impact at the block after it starts), the same exact forced
response while each contact lasts, with the terms padded to the batch's largest mode and impact counts (padding
has zero amplitude).  In float64 (the default) it equals the NumPy path to rounding; ``dtype=torch.float32``
trades accuracy for speed on a GPU.  This module takes the terms as plain objects and does not import the
generator (``av_models`` imports ``synth`` only in :mod:`av_models.data`).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

__all__ = ["synthesize_terms_batch", "synthesize_plans_batch"]


def _stack(rows: Sequence, shape: tuple[int, ...], dtype, device, fill=0.0) -> torch.Tensor:
    out = torch.full(shape, fill, dtype=dtype, device=device)
    for b, row in enumerate(rows):
        value = torch.as_tensor(row, dtype=dtype, device=device)
        if value.numel():
            out[(b,) + tuple(slice(0, n) for n in value.shape)] = value
    return out


def synthesize_terms_batch(terms: Sequence, *, device: str | torch.device = "cpu", block_size: int = 512,
                           dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Samples of each of ``terms`` (:class:`synth.sound.audio.ModalTerms`), ``(len(terms), max n_samples)``.

    Row ``b`` holds ``terms[b]``'s ``n_samples`` samples as float32, zero after them.  All terms must share one
    sample rate and one quantity (``order``).

    Raises
    ------
    ValueError
        Mixed sample rates or quantities, an empty batch, or a sample that does not fit float32.
    """
    terms = list(terms)
    if not terms:
        raise ValueError("synthesize_terms_batch: the batch is empty")
    rates = {int(t.sample_rate_hz) for t in terms}
    orders = {int(t.order) for t in terms}
    if len(rates) != 1 or len(orders) != 1:
        raise ValueError(f"synthesize_terms_batch: one sample rate and one quantity per batch; got rates {sorted(rates)} "
                         f"and orders {sorted(orders)}")
    fs, order = rates.pop(), orders.pop()
    device = torch.device(device)
    real = dtype
    cplx = torch.complex128 if real == torch.float64 else torch.complex64
    n_b = torch.tensor([int(t.n_samples) for t in terms], device=device)
    B, N = len(terms), int(n_b.max())
    M = max(max(t.poles.shape[0] for t in terms), 1)
    K = max(max(t.times_s.shape[0] for t in terms), 1)
    out = torch.zeros((B, N), dtype=real, device=device)
    if N == 0:
        return out.to(torch.float32)
    # padded modes: a decaying pole with zero amplitude; padded impacts: zero amplitude, after the clip
    s = _stack([t.poles for t in terms], (B, M), cplx, device, fill=-1.0)
    times = _stack([t.times_s for t in terms], (B, K), real, device, fill=float(N + 1) / fs)
    amplitudes = _stack([t.amplitudes for t in terms], (B, K, M), cplx, device)
    coeffs = _stack([t.pulse_coeffs for t in terms], (B, K, M), cplx, device)
    starts = _stack([t.pulse_starts_s for t in terms], (B, K), real, device)
    taus = _stack([t.pulse_durations_s for t in terms], (B, K), real, device)

    block = int(block_size)
    n_blocks = -(-N // block)
    step = s / fs
    m = torch.arange(block, device=device)
    powers = torch.exp(m[None, :, None].to(cplx) * step[:, None, :])  # (B, block, M)
    z_block = torch.exp(block * step)

    first = torch.ceil(times * fs - 1e-9).to(torch.int64)
    valid = first < n_b[:, None]
    frac = (first.to(real) - times * fs).to(cplx)
    amplitudes = torch.where(valid[..., None], amplitudes * torch.exp(frac[..., None] * step[:, None, :]),
                             torch.zeros((), dtype=cplx, device=device))
    first = torch.where(valid, first, torch.zeros_like(first))
    block_of = first // block
    offset = first - block_of * block

    flat = out.view(-1)
    row = (torch.arange(B, device=device) * N)[:, None, None]
    # each impact's partial response inside its own block
    partial = torch.einsum("bjm,bkm->bjk", powers, amplitudes).imag  # (B, block, K)
    target = first[:, None, :] + m[None, :, None]
    inside = (m[None, :, None] < (block - offset)[:, None, :]) & (target < n_b[:, None, None]) & valid[:, None, :]
    flat.index_add_(0, (row + target)[inside], partial[inside].to(real))

    # state injections at the start of the following block, then the block recursion
    injections = torch.zeros((B, n_blocks + 1, M), dtype=cplx, device=device)
    inject = amplitudes * torch.exp((block - offset).to(cplx)[..., None] * step[:, None, :])
    slot = torch.clamp(block_of + 1, max=n_blocks)
    injections.scatter_add_(1, slot[..., None].expand(B, K, M), inject)
    states = torch.empty((B, n_blocks, M), dtype=cplx, device=device)
    state = torch.zeros((B, M), dtype=cplx, device=device)
    for b in range(n_blocks):
        state = state * z_block + injections[:, b]
        states[:, b] = state
    body = torch.einsum("bjm,bnm->bnj", powers, states).imag.reshape(B, n_blocks * block)[:, :N]
    out += torch.where(torch.arange(N, device=device)[None, :] < n_b[:, None], body.to(real),
                       torch.zeros((), dtype=real, device=device))

    # while each contact lasts: the exact forced response
    pulsed = taus > 0
    if bool(pulsed.any()):
        tau = torch.where(pulsed, taus, torch.ones_like(taus))
        p_first = torch.ceil(starts * fs - 1e-9).to(torch.int64)
        p_end = torch.ceil((starts + tau) * fs - 1e-9).to(torch.int64)
        counts = torch.where(pulsed, torch.clamp(p_end - p_first, min=0), torch.zeros_like(p_first))
        n_max = int(counts.max())
        if n_max > 0:
            mp = torch.arange(n_max, device=device)
            index = p_first[..., None] + mp  # (B, K, n_max)
            u = index.to(real) / fs - starts[..., None]
            a = math.pi / tau
            ia = (1j * a[..., None]).to(cplx)  # (B, K, 1)
            s3 = s[:, None, :]
            near = ((ia - s3).abs() < 1e-7 * a[..., None]) | ((ia + s3).abs() < 1e-7 * a[..., None])
            s_k = torch.where(near, s3 * (1.0 + 1e-7), s3)  # (B, K, M)
            big_a, big_b = 1.0 / (ia - s_k), 1.0 / (-ia - s_k)
            p_powers = torch.exp(mp[None, :, None].to(cplx) * step[:, None, :])  # (B, n_max, M)
            au = a[..., None] * u
            e_plus, e_minus = torch.exp(1j * au.to(cplx)), torch.exp(-1j * au.to(cplx))
            force = 0.5 * a[..., None] * torch.sin(au)
            force_rate = 0.5 * a[..., None] ** 2 * torch.cos(au)
            weighted = coeffs * s3 ** order
            quarter = (a[..., None] / 4j).to(cplx)
            total = quarter * (e_plus * (weighted * big_a).sum(-1)[..., None]
                               - e_minus * (weighted * big_b).sum(-1)[..., None])
            decaying = weighted * (big_a - big_b) * torch.exp(s_k * u[..., :1].to(cplx))
            total = total - quarter * torch.einsum("bnm,bkm->bkn", p_powers, decaying)
            if order >= 1:
                total = total + force * (coeffs * s3 ** (order - 1)).sum(-1)[..., None]
            if order == 2:
                total = total + force_rate * coeffs.sum(-1)[..., None]
            keep = ((mp < counts[..., None]) & (index < n_b[:, None, None]) & (index >= 0) & pulsed[..., None])
            flat.index_add_(0, (row + index)[keep], total.imag[keep].to(real))
    samples = out.to(torch.float32)
    if not bool(torch.isfinite(samples).all()):
        raise ValueError("synthesize_terms_batch: synthesized samples do not fit float32")
    return samples


def synthesize_plans_batch(plans: Sequence, *, device: str | torch.device = "cpu", block_size: int = 512,
                           dtype: torch.dtype = torch.float64, bucket_size: int = 32) -> list[list]:
    """Each plan's (:class:`synth.dataset.clip.ClipPlan`) per-object samples: a list per plan of float32 NumPy
    arrays, for :func:`synth.dataset.clip.finish_clip`.

    The objects of all plans are sorted by size (modes times impacts) and synthesized ``bucket_size`` at a
    time with :func:`synthesize_terms_batch`, so that little of a batch is padding."""
    flat = [(p, t) for p, plan in enumerate(plans) for t in plan.object_terms]
    per_plan: list[list] = [[] for _ in plans]
    if not flat:
        return per_plan
    groups: dict[tuple[int, int], list[int]] = {}
    for k, (_, t) in enumerate(flat):
        groups.setdefault((int(t.sample_rate_hz), int(t.order)), []).append(k)
    results: dict[int, object] = {}
    for members in groups.values():
        members = sorted(members, key=lambda k: (flat[k][1].n_modes * max(len(flat[k][1].times_s), 1), k))
        size = max(int(bucket_size), 1)
        for start in range(0, len(members), size):
            bucket = members[start:start + size]
            batch = synthesize_terms_batch([flat[k][1] for k in bucket], device=device, block_size=block_size,
                                           dtype=dtype).cpu().numpy()
            for row, k in enumerate(bucket):
                results[k] = batch[row, : int(flat[k][1].n_samples)]
    for k, (p, _) in enumerate(flat):
        per_plan[p].append(results[k])
    return per_plan
