"""Dataset mixture: which dataset (sensor-task pair) each batch comes from, and which samples.

Every batch comes from one dataset, chosen with weights equal, proportional to 1/size or to sqrt(size)
(the paper's default). Within a dataset samples follow seeded per-epoch permutations. The whole plan is
a pure function of (seed, batch number, per-dataset cursors), so all DDP ranks pick the same dataset for
the same step (they use the same decoder: no unused-parameter mismatch), each rank takes its own slice of
the global batch, and a resumed run replays exactly the batches the interrupted one would have seen.

Pose batches pair each sample with a partner. `roll` (the default, as the official T3 code does) pairs the batch
with a roll of itself, so a batch of B pairs decodes and encodes B images instead of 2B (the encoder and trunk run
once per image; the pose head takes the tokens rolled); `random` draws a partner per sample from the whole
dataset (2B images).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tacsim.errors import UserError

WEIGHTINGS = ("sqrt", "equal", "inverse")
PAIRINGS = ("roll", "random")   # pose pairs: the batch against a roll of itself, or a random partner per sample


def mixture_weights(sizes, mode: str = "sqrt", overrides=None) -> np.ndarray:
    """Probability of each dataset; overrides[i] (if not None) multiplies dataset i's weight."""
    sizes = np.asarray(sizes, dtype=float)
    if mode == "equal":
        w = np.ones_like(sizes)
    elif mode == "inverse":
        w = 1.0 / sizes
    elif mode == "sqrt":
        w = np.sqrt(sizes)
    else:
        raise UserError(f"data.weighting: {mode!r}; allowed: {', '.join(WEIGHTINGS)}")
    if overrides is not None:
        w = w * np.asarray([1.0 if o is None else float(o) for o in overrides])
    if not np.isfinite(w).all() or w.sum() <= 0:
        raise UserError("data.datasets[*].weight: the dataset weights must be positive")
    return w / w.sum()


@dataclass
class BatchSpec:
    """What one worker must load: this rank's sample indices of one dataset (+ pose partners)."""
    dataset: int
    indices: np.ndarray
    partners: np.ndarray | None
    aug_seed: tuple
    batch: int                 # global batch number (micro-batches counted)
    state: dict | None = None  # sampler state after this batch, for checkpoints


class MixtureSampler:
    """Infinite iterable of BatchSpec. `pools[d]`: the sample indices dataset d may start a batch with
    (all samples, or those with a pose partner); `partner(d, i, rng)` draws the second image of a pair."""

    def __init__(self, pools, weights, batch_size: int, seed: int, rank: int = 0, world_size: int = 1,
                 partner=None, pair=None, state: dict | None = None, pairing=None, groups=None):
        self.pools = [np.asarray(p) for p in pools]
        self.weights = np.asarray(weights, float)
        self.batch_size = batch_size
        self.seed = int(seed)
        self.rank, self.world_size = rank, world_size
        self.partner = partner
        self.pair = pair or [False] * len(pools)
        self.pairing = pairing or ["random"] * len(pools)   # per dataset, for pose datasets: PAIRINGS
        self.groups = groups or [None] * len(pools)         # per dataset: group id per sample (pair_within)
        n = len(self.pools)
        self.batches = 0
        self.cursor = np.zeros(n, np.int64)
        self.epoch = np.zeros(n, np.int64)
        if state is not None:
            self.load_state(state)

    def state(self) -> dict:
        return {"batches": int(self.batches), "cursor": self.cursor.tolist(), "epoch": self.epoch.tolist(),
                "seed": self.seed, "n_datasets": len(self.pools)}

    def load_state(self, state: dict):
        if state.get("n_datasets") != len(self.pools):
            raise UserError(f"--resume: the checkpoint's sampler has {state.get('n_datasets')} datasets, the "
                            f"config has {len(self.pools)}; resume with the config the run started with")
        self.batches = int(state["batches"])
        self.cursor = np.asarray(state["cursor"], np.int64)
        self.epoch = np.asarray(state["epoch"], np.int64)

    def _perm(self, d: int, epoch: int) -> np.ndarray:
        return np.random.default_rng([self.seed, 1, d, int(epoch)]).permutation(self.pools[d])

    def _take(self, d: int, n: int) -> np.ndarray:
        """n indices of dataset d following its epoch permutations (a short epoch tail is skipped)."""
        pool = len(self.pools[d])
        if n > pool:   # a dataset smaller than the global batch: draw whole permutations back to back
            out = [self._perm(d, self.epoch[d] + k) for k in range(-(-n // pool))]
            self.epoch[d] += len(out)
            self.cursor[d] = 0
            return np.concatenate(out)[:n]
        if self.cursor[d] + n > pool:
            self.epoch[d] += 1
            self.cursor[d] = 0
        start = self.cursor[d]
        self.cursor[d] += n
        return self._perm(d, self.epoch[d])[start:start + n]

    def next_spec(self) -> BatchSpec:
        k = self.batches
        d = int(np.random.default_rng([self.seed, 0, k]).choice(len(self.pools), p=self.weights))
        glob = self._take(d, self.batch_size * self.world_size)
        lo, hi = self.rank * self.batch_size, (self.rank + 1) * self.batch_size
        mine, partners = glob[lo:hi], None
        if self.pair[d] and self.pairing[d] == "roll":   # within this rank's batch
            partners = roll_partners(mine, self.groups[d], np.random.default_rng([self.seed, 2, k, self.rank]),
                                     lambda i, rng: self.partner(d, i, rng))
        elif self.pair[d]:
            prng = np.random.default_rng([self.seed, 2, k])
            partners = np.asarray([self.partner(d, int(i), prng) for i in glob])[lo:hi]
        self.batches += 1
        return BatchSpec(d, mine, partners, (self.seed, 3, k, self.rank), k, self.state())

    def __iter__(self):
        while True:
            yield self.next_spec()


def roll_partners(indices: np.ndarray, groups, rng: np.random.Generator, partner) -> np.ndarray:
    """Partners by roll: sample b's partner is the sample k places before it in the batch (torch.roll(batch, k)),
    k drawn from 1..n-1 (the official code also draws 0, pairing samples with themselves; never here). With groups
    (pair_within), the roll runs within each group's members of the batch; a sample alone in its group here
    gets partner(i, rng) from the rest of the dataset (one image more to load)."""
    indices = np.asarray(indices)
    keys = np.zeros(len(indices), np.int64) if groups is None else np.asarray(groups)[indices]
    partners = np.empty(len(indices), np.int64)
    for g in np.unique(keys):
        pos = np.flatnonzero(keys == g)
        if len(pos) == 1:
            partners[pos[0]] = partner(int(indices[pos[0]]), rng)
        else:
            partners[pos] = indices[np.roll(pos, int(rng.integers(1, len(pos))))]
    return partners


def eval_specs(pools, pair, partner, batch_size: int, max_batches: int | None, seed: int):
    """A fixed list of BatchSpec over each val dataset in order (deterministic pose partners)."""
    specs = []
    for d, pool in enumerate(pools):
        rng = np.random.default_rng([seed, 4, d])
        idx = np.asarray(pool)
        nb = -(-len(idx) // batch_size)
        if max_batches:
            nb = min(nb, max_batches)
        for b in range(nb):
            ind = idx[b * batch_size:(b + 1) * batch_size]
            partners = np.asarray([partner(d, int(i), rng) for i in ind]) if pair[d] else None
            specs.append(BatchSpec(d, ind, partners, (seed, 5, d, b), b))
    return specs
