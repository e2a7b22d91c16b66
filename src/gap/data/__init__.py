"""Random-policy datasets: collection, Minari storage and in-memory loading."""

from gap.data.dataset import Dataset
from gap.data.storage import load

__all__ = ["Dataset", "load"]
