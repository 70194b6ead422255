"""Evaluation: stage-1 retrieval, recall and pose metrics, reranking."""
from cbev.eval.retrieval import retrieve

__all__ = ["retrieve"]
