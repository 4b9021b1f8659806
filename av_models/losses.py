"""Per-slot losses and accuracies, masked so absent objects count for nothing.

Zhang et al. (ICCV 2017, Sec. 6.2): for material, "n k-dim vectors with cross
entropy loss, where n is the number of objects in the scene and k is the number
of material types"; for shape attributes, "n 9-dim vectors with binary cross
entropy loss". A batch mixes scenes with different object counts, so the network
predicts a fixed ``n_slots`` and ``slot_mask`` (``(batch, n_slots)`` bool, True
where an object is present) says which slots are real. Absent slots are dropped
*before* the loss is computed: their logits get exactly zero gradient and their
targets (often a padding value such as -1) are never read.

Losses average over present objects across the whole batch, so each object
weighs the same whatever the size of its scene. With no present slot at all the
loss is a zero that still backpropagates (zero gradients), so a training step
never fails on an all-empty batch.

:func:`match_slots` makes either loss permutation-invariant: per clip it assigns the present
objects to the slots by the assignment of least loss (the Hungarian algorithm, scipy's
``linear_sum_assignment``; the set-prediction loss of Carion et al., ECCV 2020) and returns the
index that reorders the targets to that assignment (:func:`gather_slots`).

:func:`view_consistency_loss` is not a per-slot loss: it asks the embeddings of two views of the same
clips (one dry clip heard through two recording chains) to agree, against the other clips of the batch
(NT-Xent, the contrastive loss of SimCLR; Chen et al., ICML 2020).
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

__all__ = [
    "masked_material_loss",
    "masked_attribute_loss",
    "masked_material_accuracy",
    "masked_attribute_accuracy",
    "match_slots",
    "gather_slots",
    "view_consistency_loss",
]


def _check_logits(logits: torch.Tensor, name: str = "logits") -> None:
    if not isinstance(logits, torch.Tensor) or logits.ndim != 3:
        shape = tuple(logits.shape) if isinstance(logits, torch.Tensor) else type(logits).__name__
        raise ValueError(f"'{name}' must be a tensor of shape (batch, n_slots, n_outputs); got {shape}")
    if not logits.is_floating_point():
        raise ValueError(f"'{name}' must be floating point; got dtype {logits.dtype}")


def _check_mask(slot_mask: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
    """Return ``slot_mask`` as a bool tensor of shape ``logits.shape[:2]``; 0/1 numbers are accepted."""
    if not isinstance(slot_mask, torch.Tensor):
        raise ValueError(f"'slot_mask' must be a tensor of shape {tuple(logits.shape[:2])}; got {type(slot_mask).__name__}")
    if tuple(slot_mask.shape) != tuple(logits.shape[:2]):
        raise ValueError(
            f"'slot_mask' must have shape (batch, n_slots) = {tuple(logits.shape[:2])}; got {tuple(slot_mask.shape)}"
        )
    if slot_mask.dtype != torch.bool:
        if not bool(((slot_mask == 0) | (slot_mask == 1)).all()):
            raise ValueError("'slot_mask' must be boolean (or hold only 0 and 1)")
        slot_mask = slot_mask != 0
    return slot_mask.to(logits.device)


def _material_inputs(
    logits: torch.Tensor, targets: torch.Tensor, slot_mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Present slots only: ``(n_present, n_classes)`` logits and ``(n_present,)`` class indices."""
    _check_logits(logits)
    if not isinstance(targets, torch.Tensor) or tuple(targets.shape) != tuple(logits.shape[:2]):
        shape = tuple(targets.shape) if isinstance(targets, torch.Tensor) else type(targets).__name__
        raise ValueError(
            f"'targets' must be class indices of shape (batch, n_slots) = {tuple(logits.shape[:2])}; got {shape}"
        )
    if targets.is_floating_point() or targets.dtype == torch.bool or targets.is_complex():
        raise ValueError(f"'targets' must be integer class indices; got dtype {targets.dtype}")
    mask = _check_mask(slot_mask, logits)
    present_targets = targets.to(logits.device)[mask].long()
    n_classes = logits.shape[-1]
    bad = (present_targets < 0) | (present_targets >= n_classes)
    if bool(bad.any()):
        raise ValueError(
            f"'targets' of present slots must lie in [0, {n_classes}); got {present_targets[bad].unique().tolist()}"
        )
    return logits[mask], present_targets


def _attribute_inputs(
    logits: torch.Tensor, targets: torch.Tensor, slot_mask: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Present slots only: ``(n_present, n_attributes)`` logits and float targets in [0, 1]."""
    _check_logits(logits)
    if not isinstance(targets, torch.Tensor) or tuple(targets.shape) != tuple(logits.shape):
        shape = tuple(targets.shape) if isinstance(targets, torch.Tensor) else type(targets).__name__
        raise ValueError(
            f"'targets' must have the shape of 'logits', (batch, n_slots, n_attributes) = {tuple(logits.shape)}; "
            f"got {shape}"
        )
    mask = _check_mask(slot_mask, logits)
    present_targets = targets.to(logits.device)[mask].to(logits.dtype)
    if bool(((present_targets < 0) | (present_targets > 1) | ~torch.isfinite(present_targets)).any()):
        raise ValueError("'targets' of present slots must be in [0, 1] (0/1 attribute labels)")
    return logits[mask], present_targets


def _zero_loss(logits: torch.Tensor) -> torch.Tensor:
    """A 0 connected to ``logits``, so ``backward()`` works and gives zero gradients."""
    return logits.sum() * 0.0


def masked_material_loss(logits: torch.Tensor, targets: torch.Tensor, slot_mask: torch.Tensor) -> torch.Tensor:
    """Cross-entropy over present slots, averaged over present objects.

    Parameters
    ----------
    logits : Tensor of shape (batch, n_slots, n_classes), float
    targets : Tensor of shape (batch, n_slots), integer
        Class indices in [0, n_classes) where present; anything (e.g. -1) elsewhere.
    slot_mask : Tensor of shape (batch, n_slots), bool
        True where an object is present.

    Returns
    -------
    Tensor, scalar
    """
    present_logits, present_targets = _material_inputs(logits, targets, slot_mask)
    if present_targets.numel() == 0:
        return _zero_loss(logits)
    return F.cross_entropy(present_logits, present_targets)


def masked_attribute_loss(logits: torch.Tensor, targets: torch.Tensor, slot_mask: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy (with logits) over present slots, averaged over their attributes.

    Parameters
    ----------
    logits : Tensor of shape (batch, n_slots, n_attributes), float
    targets : Tensor of shape (batch, n_slots, n_attributes)
        0/1 labels (bool, int or float; soft labels in [0, 1] allowed) where present.
    slot_mask : Tensor of shape (batch, n_slots), bool

    Returns
    -------
    Tensor, scalar
    """
    present_logits, present_targets = _attribute_inputs(logits, targets, slot_mask)
    if present_targets.numel() == 0:
        return _zero_loss(logits)
    return F.binary_cross_entropy_with_logits(present_logits, present_targets)


@torch.no_grad()
def masked_material_accuracy(logits: torch.Tensor, targets: torch.Tensor, slot_mask: torch.Tensor) -> float:
    """Fraction of present objects whose arg-max class is right; NaN if no slot is present."""
    present_logits, present_targets = _material_inputs(logits, targets, slot_mask)
    if present_targets.numel() == 0:
        return float("nan")
    return float((present_logits.argmax(dim=-1) == present_targets).float().mean())


@torch.no_grad()
def masked_attribute_accuracy(
    logits: torch.Tensor, targets: torch.Tensor, slot_mask: torch.Tensor, *, threshold: float = 0.5
) -> torch.Tensor:
    """Per-attribute accuracy over present objects, shape ``(n_attributes,)`` (NaN if none present).

    An attribute is predicted present when ``sigmoid(logit) >= threshold``; targets
    are compared as ``target >= 0.5``. The mean of the result is the "Avg" column
    of the paper's Table 1.
    """
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"'threshold' must be a probability in (0, 1); got {threshold!r}")
    present_logits, present_targets = _attribute_inputs(logits, targets, slot_mask)
    if present_targets.shape[0] == 0:
        return torch.full((logits.shape[-1],), float("nan"))
    predicted = torch.sigmoid(present_logits) >= threshold
    return (predicted == (present_targets >= 0.5)).float().mean(dim=0).cpu()


@torch.no_grad()
def match_slots(logits: torch.Tensor, targets: torch.Tensor, slot_mask: torch.Tensor, *, task: str) -> torch.Tensor:
    """Per clip, the slot order of the targets that minimizes the loss (a permutation-invariant loss).

    Parameters
    ----------
    logits : Tensor of shape (batch, n_slots, n_outputs)
    targets : Tensor of shape (batch, n_slots) (``task='material'``: class indices) or
        (batch, n_slots, n_attributes) (``task='attributes'``: 0/1)
    slot_mask : Tensor of shape (batch, n_slots), bool
    task : {'material', 'attributes'}
        The cost of giving object ``j`` to slot ``s``: its cross-entropy, or its binary cross-entropy
        summed over the attributes.

    Returns
    -------
    index : int64 Tensor of shape (batch, n_slots)
        Slot ``s`` of clip ``b`` is to be trained on target slot ``index[b, s]``; each present object
        goes to exactly one slot, and the slots left over point at empty target slots.  Apply it with
        :func:`gather_slots` to the targets, the mask and any other per-slot target.
    """
    from scipy.optimize import linear_sum_assignment

    if task not in ("material", "attributes"):
        raise ValueError(f"'task' must be 'material' or 'attributes'; got {task!r}")
    _check_logits(logits, "logits")
    mask = _check_mask(slot_mask, logits).cpu()
    n_batch, n_slots = mask.shape
    if task == "material":
        _material_inputs(logits, targets, slot_mask)  # checks the shapes and the classes of present slots
        log_p = F.log_softmax(logits.float(), dim=-1).cpu()  # (batch, slot, class)
        safe = torch.where(mask, targets.cpu(), torch.zeros_like(targets.cpu()))
        # cost[b, s, j] = -log p_b,s(class of object j)
        cost = -torch.gather(log_p, 2, safe[:, None, :].expand(n_batch, n_slots, n_slots))
    else:
        _attribute_inputs(logits, targets, slot_mask)
        x = logits.float().cpu()[:, :, None, :]  # (batch, slot, 1, attribute)
        y = targets.float().cpu()[:, None, :, :]  # (batch, 1, object, attribute)
        cost = F.binary_cross_entropy_with_logits(x.expand(-1, -1, n_slots, -1), y.expand(-1, n_slots, -1, -1),
                                                  reduction="none").sum(-1)
    index = torch.arange(n_slots).repeat(n_batch, 1)
    for b in range(n_batch):
        present = torch.nonzero(mask[b]).flatten()
        if len(present) == 0:
            continue
        rows, cols = linear_sum_assignment(cost[b][:, present].double().numpy())
        empty = [int(j) for j in range(n_slots) if not mask[b, j]]
        chosen = [-1] * n_slots
        for row, col in zip(rows, cols):
            chosen[int(row)] = int(present[col])
        index[b] = torch.tensor([c if c >= 0 else empty.pop(0) for c in chosen])
    return index.to(logits.device)


def gather_slots(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``values`` (batch, n_slots, ...) reordered along the slots by ``index`` from :func:`match_slots`."""
    if values.shape[:2] != index.shape:
        raise ValueError(f"'values' must have shape (batch, n_slots, ...) = {tuple(index.shape)} first; "
                         f"got {tuple(values.shape)}")
    gather = index.to(values.device).reshape(*index.shape, *([1] * (values.ndim - 2))).expand(values.shape)
    return torch.gather(values, 1, gather)


def view_consistency_loss(first: torch.Tensor, second: torch.Tensor, *, temperature: float = 0.1) -> torch.Tensor:
    """NT-Xent between two views of the same ``batch`` clips: row ``i`` of ``first`` and row ``i`` of
    ``second`` are a positive pair, every other row of either view a negative (Chen et al., ICML 2020).

    The embeddings are L2-normalized; the ``2 batch`` rows' cosine similarities over ``temperature``
    are the logits of a ``2 batch - 1``-way classification of each row's partner, averaged over rows.
    A batch of one clip has no negatives: the loss is then a zero that still backpropagates.

    Parameters
    ----------
    first, second : Tensor of shape (batch, dim), floating point
    temperature : float > 0, default=0.1

    Returns
    -------
    Tensor of shape (): between 0 (each row nearest its partner by far) and about ``log(2 batch - 1)``
    for embeddings that tell nothing apart.
    """
    for name, value in (("first", first), ("second", second)):
        if not isinstance(value, torch.Tensor) or value.ndim != 2 or not value.is_floating_point():
            shape = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
            raise ValueError(f"'{name}' must be a floating-point tensor of shape (batch, dim); got {shape}")
    if first.shape != second.shape:
        raise ValueError(f"'first' and 'second' must have the same shape; got {tuple(first.shape)} and "
                         f"{tuple(second.shape)}")
    if not (isinstance(temperature, (int, float)) and temperature > 0):
        raise ValueError(f"'temperature' must be a number > 0; got {temperature!r}")
    n = first.shape[0]
    if n < 2:
        return (first.sum() + second.sum()) * 0.0
    z = F.normalize(torch.cat([first, second]).float(), dim=1)
    similarity = z @ z.T / float(temperature)
    similarity = similarity.masked_fill(torch.eye(2 * n, dtype=torch.bool, device=z.device), float("-inf"))
    partner = torch.cat([torch.arange(n, 2 * n), torch.arange(0, n)]).to(z.device)
    return F.cross_entropy(similarity, partner)
