"""Batches of training queries with unique aerials and globally mined hard negatives.

A batch is a list of query row indices. Its aerials are the queries' positives, so a batch
is a one-to-one assignment even when several panoramas share an aerial (VIGOR): no two
queries of a batch have the same positive aerial.

Mining (the idea of Sample4Geo, facts only): the epoch walks the queries in a seeded random
order. Each query not yet used seeds a group: the seed, then `neighbour_select` of its
neighbours, namely its `neighbour_nearest` nearest ones and the rest drawn at random from the
following ones up to rank `neighbour_range`. Groups fill batches of `batch_size`; when a batch
is full the next one starts. Neighbours are counted in distinct aerials: a neighbour table
names, for each query, queries whose positive aerials are its hard negatives, and when the
named query is already used this epoch another unused query of the same aerial stands in.
Defaults scale with the batch size n: select n/2, nearest n/4, range n (n = 128 gives the
32 nearest plus 32 drawn from the next 96).

Neighbour tables: GPS neighbours (great-circle distance from the query to the aerial centres,
the same order as haversine) for the first epochs; then tables built from stored embeddings,
which the training loop computes and hands over with `set_neighbours`.

`min_distance_m` (Table 7): no query of a batch lies closer than that to the positive aerial of
another query of the batch (the negatives of a query), checked both ways.

Incomplete batches are dropped (the loss and DDP want n rows), so an epoch covers each query
at most once. Same seed and epoch, same batches; `state_dict` holds the position in the epoch.
"""
from __future__ import annotations

from collections import deque
from typing import Iterator

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import ArrayLike

from cbev.errors import ConfigError
from cbev.geo import EARTH_MEAN_RADIUS_M

def unit_sphere(latlon: ArrayLike) -> np.ndarray:
    """(n, 2) lat/lon in degrees -> (n, 3) unit vectors. The dot product of two is the cosine of
    their central angle (`cbev.geo.haversine_rad`), so a larger dot product = a nearer point."""
    lat, lon = np.radians(np.asarray(latlon, dtype=np.float64)).T
    return np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], axis=1)


def topk_excluding(query: torch.Tensor, keys: torch.Tensor, exclude: torch.Tensor, k: int,
                   chunk: int = 1024) -> torch.Tensor:
    """For each query row, the indices of the k keys of largest dot product, key `exclude[i]`
    left out, in decreasing order; computed over chunks of queries to bound memory."""
    out = torch.empty((query.shape[0], k), dtype=torch.long)
    for start in range(0, query.shape[0], chunk):
        sim = query[start:start + chunk] @ keys.T
        rows = torch.arange(sim.shape[0], device=sim.device)
        sim[rows, exclude[start:start + chunk].to(sim.device)] = -torch.inf
        out[start:start + chunk] = sim.topk(k, dim=1, sorted=True).indices.cpu()
    return out


def _positive_int(value: int, key: str) -> int:
    if int(value) != value or value < 1:
        raise ValueError(f"{key} must be a positive integer, got {value!r}")
    return int(value)


class HardNegativeBatchSampler:
    """Epochs of mined batches of query row indices (use as a DataLoader `batch_sampler`)."""

    def __init__(self, aerial_ids: ArrayLike, batch_size: int, *,
                 query_latlon: ArrayLike | None = None, aerial_latlon: ArrayLike | None = None,
                 seed: int = 0, mine_gps: bool = True, neighbour_select: int | None = None,
                 neighbour_nearest: int | None = None, neighbour_range: int | None = None,
                 min_distance_m: float = 0.0, chunk: int = 1024) -> None:
        """`aerial_ids[i]`: positive aerial of query i (e.g. the `pos` column);
        `query_latlon`, `aerial_latlon`: (n, 2) degrees of each query and of its positive
        aerial's centre (default: the query's own position, right for CVUSA / CVACT)."""
        ids = np.asarray(aerial_ids)
        if ids.ndim != 1 or len(ids) == 0:
            raise ValueError("aerial_ids must be a non-empty 1-D array")
        self.n_queries = len(ids)
        self._aerial_values, self._code = np.unique(ids, return_inverse=True)
        self.n_aerials = len(self._aerial_values)
        self.batch_size = _positive_int(batch_size, "batch_size")
        if self.batch_size > self.n_aerials:
            raise ConfigError(f"batch_size {batch_size} exceeds the {self.n_aerials} distinct aerials",
                              key="batch_size")
        self.seed = int(seed)
        n = self.batch_size
        self.neighbour_select = _positive_int(neighbour_select if neighbour_select is not None
                                              else max(1, n // 2), "neighbour_select")
        self.neighbour_nearest = int(neighbour_nearest if neighbour_nearest is not None
                                     else self.neighbour_select // 2)
        self.neighbour_range = _positive_int(neighbour_range if neighbour_range is not None
                                             else max(n, self.neighbour_select), "neighbour_range")
        if not 0 <= self.neighbour_nearest <= self.neighbour_select <= self.neighbour_range:
            raise ValueError("need 0 <= neighbour_nearest <= neighbour_select <= neighbour_range, got "
                              f"{self.neighbour_nearest}, {self.neighbour_select}, {self.neighbour_range}")
        self.min_distance_m = float(min_distance_m)
        self.chunk = _positive_int(chunk, "chunk")

        # One representative query per aerial (its first) and the aerial's centre.
        self._first_query = np.unique(self._code, return_index=True)[1]
        self._q_xyz = self._a_xyz = None
        if query_latlon is not None:
            q_ll = self._latlon(query_latlon, "query_latlon")
            a_ll = q_ll if aerial_latlon is None else self._latlon(aerial_latlon, "aerial_latlon")
            self._q_xyz, self._a_xyz = unit_sphere(q_ll), unit_sphere(a_ll)
        elif mine_gps or self.min_distance_m > 0:
            raise ValueError("GPS mining and min_distance_m need query_latlon")
        # dot(query, aerial) <= cos(d / R)  <=>  great-circle distance >= d
        self._max_dot = np.cos(self.min_distance_m / EARTH_MEAN_RADIUS_M)

        self.rank, self.world_size = 0, 1
        self.epoch, self._position = 0, 0
        self._cache: tuple[int, list[np.ndarray]] | None = None
        self._table: np.ndarray | None = None
        self.neighbour_source = "random"
        if mine_gps:
            self.set_neighbours(self.gps_table(), source="gps")

    @classmethod
    def from_frames(cls, queries, references, batch_size: int, **kwargs) -> "HardNegativeBatchSampler":
        """From a DatasetIndex's query rows (already restricted to the training rows) and its
        references; batch items are row positions 0..len(queries)-1 of `queries`."""
        pos = queries["pos"].to_numpy()
        return cls(pos, batch_size, query_latlon=queries[["lat", "lon"]].to_numpy(float),
                   aerial_latlon=references[["lat", "lon"]].to_numpy(float)[pos], **kwargs)

    def _latlon(self, latlon: ArrayLike, key: str) -> np.ndarray:
        arr = np.asarray(latlon, dtype=np.float64)
        if arr.shape != (self.n_queries, 2) or not np.isfinite(arr).all():
            raise ValueError(f"must be a finite ({self.n_queries}, 2) array of lat/lon degrees, "
                              f"got shape {arr.shape}")
        return arr

    # -- neighbour tables -------------------------------------------------------------------
    def _aerial_table(self, query_vecs: torch.Tensor, aerial_vecs: torch.Tensor) -> np.ndarray:
        """Rows: for each query, representative queries of its neighbour_range nearest aerials
        (largest dot product, own aerial excluded)."""
        k = min(self.neighbour_range, self.n_aerials - 1)
        if k == 0:
            return np.full((self.n_queries, 1), -1, dtype=np.int64)
        own = torch.from_numpy(self._code)
        nearest = topk_excluding(query_vecs, aerial_vecs, own, k, self.chunk).numpy()
        return self._first_query[nearest]

    def gps_table(self) -> np.ndarray:
        """Neighbour table by great-circle distance from each query to the aerial centres."""
        if self._q_xyz is None:
            raise ValueError("GPS neighbours need query_latlon")
        a_xyz = self._a_xyz[self._first_query]
        return self._aerial_table(torch.from_numpy(self._q_xyz), torch.from_numpy(a_xyz))

    @torch.no_grad()
    def embedding_table(self, query_emb: torch.Tensor, aerial_emb: torch.Tensor) -> np.ndarray:
        """Neighbour table by cosine similarity of stored embeddings: `query_emb` (n_queries, d)
        in sampler row order; `aerial_emb` rows indexed by the aerial ids given at construction."""
        if query_emb.shape[0] != self.n_queries:
            raise ValueError(f"query_emb has {query_emb.shape[0]} rows, expected {self.n_queries}")
        ids = torch.from_numpy(self._aerial_values.astype(np.int64))
        if ids.min() < 0 or ids.max() >= aerial_emb.shape[0]:
            raise ValueError(f"aerial ids reach {int(ids.max())} but aerial_emb has "
                              f"{aerial_emb.shape[0]} rows")
        q = F.normalize(query_emb.float(), dim=1)
        a = F.normalize(aerial_emb[ids.to(aerial_emb.device)].float(), dim=1).to(q.device)
        return self._aerial_table(q, a)

    def set_neighbours(self, table: ArrayLike | None, source: str = "embedding") -> None:
        """Use `table` (n_queries, k) of neighbour query indices, nearest first (-1 = none);
        None gives random batches (no mining)."""
        if table is None:
            self._table, self.neighbour_source = None, "random"
        else:
            t = np.asarray(table.cpu() if isinstance(table, torch.Tensor) else table)
            if t.ndim != 2 or t.shape[0] != self.n_queries or not np.issubdtype(t.dtype, np.integer):
                raise ValueError(f"neighbour table must be an integer ({self.n_queries}, k) array, "
                                  f"got {t.dtype} {t.shape}")
            if t.size and (t.min() < -1 or t.max() >= self.n_queries):
                raise ValueError("neighbour table holds indices outside 0.."
                                  f"{self.n_queries - 1} (or -1)")
            self._table, self.neighbour_source = t.astype(np.int64), str(source)
        self._cache = None

    @property
    def neighbours(self) -> np.ndarray | None:
        return self._table

    # -- epochs --------------------------------------------------------------------------------
    def set_epoch(self, epoch: int) -> None:
        """Select the epoch; a different epoch restarts at its first batch, the same one keeps
        the position (so a resumed run continues where it stopped)."""
        if int(epoch) != self.epoch:
            self.epoch, self._position = int(epoch), 0

    def shard(self, rank: int, world_size: int) -> "HardNegativeBatchSampler":
        """Yield only rank `rank`'s contiguous share of every batch (batch_size / world_size rows)."""
        if world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} outside 0..{world_size - 1}")
        if self.batch_size % world_size:
            raise ValueError(f"batch_size {self.batch_size} is not divisible by the world size "
                              f"{world_size}")
        self.rank, self.world_size = int(rank), int(world_size)
        return self

    def batches(self, epoch: int | None = None) -> list[np.ndarray]:
        """All full batches of an epoch (whole batches, not shards)."""
        epoch = self.epoch if epoch is None else int(epoch)
        if self._cache is None or self._cache[0] != epoch:
            self._cache = (epoch, self._build(epoch))
        return self._cache[1]

    def __len__(self) -> int:
        return len(self.batches())

    def __iter__(self) -> Iterator[list[int]]:
        batches = self.batches()
        if self._position >= len(batches):
            self._position = 0  # a finished epoch iterated again replays it
        m = self.batch_size // self.world_size
        lo = self.rank * m
        while self._position < len(batches):
            batch = batches[self._position]
            self._position += 1
            yield batch[lo:lo + m].tolist()

    def _candidates(self, seed: int, rng: np.random.Generator) -> np.ndarray:
        """Aerial codes of the neighbours a seed brings along: the nearest, then random draws."""
        row = self._table[seed]
        aerials = self._code[row[row >= 0]]
        aerials = aerials[aerials != self._code[seed]]
        _, first = np.unique(aerials, return_index=True)
        pool = aerials[np.sort(first)][: self.neighbour_range]
        near = pool[: self.neighbour_nearest]
        rest = pool[self.neighbour_nearest:]
        n_far = min(self.neighbour_select - len(near), len(rest))
        far = rng.choice(rest, size=n_far, replace=False) if n_far > 0 else rest[:0]
        return np.concatenate([near, far])

    def _build(self, epoch: int) -> list[np.ndarray]:
        n, size = self.n_queries, self.batch_size
        rng = np.random.default_rng([self.seed, epoch])
        order = rng.permutation(n)
        # Queries grouped by aerial, each group in epoch order: the stand-ins for an aerial.
        rank_in_order = np.empty(n, dtype=np.int64)
        rank_in_order[order] = np.arange(n)
        members = np.lexsort((rank_in_order, self._code))
        group_end = np.cumsum(np.bincount(self._code, minlength=self.n_aerials))
        pointer = group_end - np.bincount(self._code, minlength=self.n_aerials)

        used = np.zeros(n, dtype=bool)
        aerial_taken = np.zeros(self.n_aerials, dtype=bool)
        check = self.min_distance_m > 0
        q_xyz, a_xyz = self._q_xyz, self._a_xyz
        batch: list[int] = []
        batch_q = np.empty((size, 3)) if check else None
        batch_a = np.empty((size, 3)) if check else None
        batches: list[np.ndarray] = []
        pending, deferred = deque(order.tolist()), []

        def admissible(q: int) -> bool:
            if used[q] or aerial_taken[self._code[q]]:
                return False
            if check and batch:
                k = len(batch)
                if (batch_a[:k] @ q_xyz[q]).max() > self._max_dot \
                        or (batch_q[:k] @ a_xyz[q]).max() > self._max_dot:
                    return False
            return True

        def add(q: int) -> None:
            if check:
                batch_q[len(batch)], batch_a[len(batch)] = q_xyz[q], a_xyz[q]
            batch.append(q)
            used[q] = True
            aerial_taken[self._code[q]] = True

        def stand_in(aerial: int) -> int | None:
            while pointer[aerial] < group_end[aerial] and used[members[pointer[aerial]]]:
                pointer[aerial] += 1
            return int(members[pointer[aerial]]) if pointer[aerial] < group_end[aerial] else None

        def close() -> None:
            if len(batch) == size:
                batches.append(np.asarray(batch, dtype=np.int64))
            aerial_taken[self._code[batch]] = False
            batch.clear()
            pending.extendleft(reversed(deferred))  # seeds that clashed get the next batch first
            deferred.clear()

        while pending or deferred:
            if not pending:  # only clashing seeds remain: give up the open batch
                close()
                continue
            q = pending.popleft()
            if used[q]:
                continue
            if not admissible(q):
                deferred.append(q)
                continue
            add(q)
            if self._table is not None and len(batch) < size:
                for aerial in self._candidates(q, rng):
                    if len(batch) >= size:
                        break
                    r = stand_in(int(aerial))
                    if r is not None and admissible(r):
                        add(r)
            if len(batch) == size:
                close()
        if batch:
            close()
        if not batches:
            raise ConfigError(f"no full batch of {size} queries can be formed from {n} queries"
                              + (f" with min_distance_m = {self.min_distance_m:g}: lower the batch "
                                 "size or the distance" if check else ""), key="batch_size")
        return batches

    # -- resume --------------------------------------------------------------------------------
    def _config(self) -> dict:
        return {"n_queries": self.n_queries, "n_aerials": self.n_aerials, "batch_size": self.batch_size,
                "seed": self.seed, "neighbour_select": self.neighbour_select,
                "neighbour_nearest": self.neighbour_nearest, "neighbour_range": self.neighbour_range,
                "min_distance_m": self.min_distance_m}

    def state_dict(self, position: int | None = None) -> dict:
        """Epoch, position and neighbour table. Pass `position` (batches of this epoch already
        trained on) when a DataLoader prefetches batches ahead of the training step."""
        table = None if self._table is None else torch.from_numpy(self._table.astype(np.int32))
        return {"config": self._config(), "epoch": self.epoch,
                "position": self._position if position is None else int(position),
                "neighbours": table, "neighbour_source": self.neighbour_source}

    def load_state_dict(self, state: dict) -> None:
        config = self._config()
        for key, value in state["config"].items():
            if config.get(key) != value:
                raise ValueError(f"sampler state was saved with {key} = {value!r}, "
                                  f"this sampler has {config.get(key)!r}")
        table = state["neighbours"]
        self.set_neighbours(None if table is None else table.cpu().numpy().astype(np.int64),
                            source=state["neighbour_source"])
        self.epoch, self._position = int(state["epoch"]), int(state["position"])
