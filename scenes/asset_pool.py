"""A fixed, seeded pool of object models per category, shared by many scenes (as the NOCS CAMERA
data set draws its objects from a fixed set of ShapeNet models).

Model k of a category is generated from its own random stream of (seed, pool key, category, k),
so two pools with different keys (say, the train and the test split) never share a shape, and a
model is the same whichever scene asks for it first. Generated models are kept in a small
least-recently-used cache (a procedural asset costs 10-80 ms to build).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from mvrope.types import CATEGORIES
from scenes.asset import ObjectAsset
from scenes.categories import generate_asset, sample_metric_scale

_POOL_STREAM = 0x706F6F6C  # "pool"
_SIZE_STREAM = 0x73697A65  # "size"


class AssetPool:
    """``models_per_category`` models of each category, named "<category>_<prefix><k:05d>"."""

    def __init__(self, seed: int, pool_key: int, prefix: str, models_per_category: int, cache_size: int = 256):
        if models_per_category < 1:
            raise ValueError(f"models_per_category must be >= 1, got {models_per_category}")
        self.seed, self.pool_key, self.prefix = seed, pool_key, prefix
        self.models_per_category = models_per_category
        self._cache: OrderedDict[tuple[str, int], ObjectAsset] = OrderedDict()
        self._cache_size = cache_size

    def model_name(self, category: str, k: int) -> str:
        return f"{category}_{self.prefix}{k:05d}"

    def model_index(self, category: str, model_name: str) -> int:
        """The k of ``model_name`` (the inverse of :meth:`model_name`); ValueError for a name this
        pool does not give."""
        digits = model_name.removeprefix(f"{category}_{self.prefix}")
        k = int(digits) if digits.isdigit() else -1
        if not 0 <= k < self.models_per_category or self.model_name(category, k) != model_name:
            raise ValueError(f"{model_name!r} is not a {category} model of this pool "
                             f"({self.model_name(category, 0)}..{self.model_name(category, self.models_per_category - 1)})")
        return k

    def scale_m(self, category: str, k: int) -> float:
        """Model ``k``'s metric box diagonal (m): one real-world size per model, drawn from its own
        stream (``scenes.categories.sample_metric_scale``), so that a model's collision hulls are
        the same in every scene (``sim.physics`` memoises them)."""
        rng = np.random.default_rng(np.random.SeedSequence(
            self.seed, spawn_key=(_POOL_STREAM, self.pool_key, CATEGORIES.index(category), k, _SIZE_STREAM)))
        return sample_metric_scale(self.get(category, k), rng)

    def get(self, category: str, k: int) -> ObjectAsset:
        """Model ``k`` (0 <= k < models_per_category) of ``category``."""
        if not 0 <= k < self.models_per_category:
            raise IndexError(f"model {k} outside the pool's 0..{self.models_per_category - 1}")
        key = (category, k)
        asset = self._cache.get(key)
        if asset is None:
            rng = np.random.default_rng(np.random.SeedSequence(
                self.seed, spawn_key=(_POOL_STREAM, self.pool_key, CATEGORIES.index(category), k)))
            asset = generate_asset(category, rng, self.model_name(category, k))
            self._cache[key] = asset
            if len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return asset
