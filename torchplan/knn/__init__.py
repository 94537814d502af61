"""k-nearest neighbours: LSH with a cuckoo hash table (approximate), brute force (exact)."""

from torchplan.knn.brute import KNNResult, knn_brute

__all__ = ["KNNResult", "knn_brute"]
