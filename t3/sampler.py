"""Dataset mixture: which dataset (sensor-task pair) each batch comes from, and which samples.

Every batch comes from one dataset, chosen with weights equal, proportional to 1/size or to sqrt(size)
(the paper's default). Within a dataset samples follow seeded per-epoch permutations. The whole plan is
a pure function of (seed, batch number, per-dataset cursors), so all DDP ranks pick the same dataset for
the same step (they use the same decoder: no unused-parameter mismatch), each rank takes its own slice of
the global batch, and a resumed run replays exactly the batches the interrupted one would have seen.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tacsim.errors import UserError

WEIGHTINGS = ("sqrt", "equal", "inverse")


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
                 partner=None, pair=None, state: dict | None = None):
        self.pools = [np.asarray(p) for p in pools]
        self.weights = np.asarray(weights, float)
        self.batch_size = batch_size
        self.seed = int(seed)
        self.rank, self.world_size = rank, world_size
        self.partner = partner
        self.pair = pair or [False] * len(pools)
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
        partners = None
        if self.pair[d]:
            prng = np.random.default_rng([self.seed, 2, k])
            partners = np.asarray([self.partner(d, int(i), prng) for i in glob])
        lo, hi = self.rank * self.batch_size, (self.rank + 1) * self.batch_size
        self.batches += 1
        return BatchSpec(d, glob[lo:hi], None if partners is None else partners[lo:hi],
                         (self.seed, 3, k, self.rank), k, self.state())

    def __iter__(self):
        while True:
            yield self.next_spec()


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
