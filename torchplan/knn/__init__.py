"""k-nearest neighbours: LSH with a cuckoo hash table (approximate), brute force (exact).

``LSHIndex(points, LSHConfig(...)).query(queries, k)`` / ``.all_knn(k)`` and the exact
``knn_brute`` return the same :class:`KNNResult`; ``knn_quality`` compares the two.
"""

from torchplan.knn.brute import KNNResult, knn_brute
from torchplan.knn.cuckoo import CuckooTable
from torchplan.knn.lsh import LSHConfig, LSHIndex
from torchplan.knn.quality import KNNQuality, knn_quality

__all__ = [
    "CuckooTable",
    "KNNQuality",
    "KNNResult",
    "LSHConfig",
    "LSHIndex",
    "knn_brute",
    "knn_quality",
]
