"""The learned disturbance: training data, and the data -> network -> model chain."""

from casroa.learning.dataset import DatasetSettings as DatasetSettings
from casroa.learning.dataset import DisturbanceDataset as DisturbanceDataset
from casroa.learning.dataset import collect_dataset as collect_dataset
from casroa.learning.dataset import load_dataset as load_dataset

__all__ = ["DatasetSettings", "DisturbanceDataset", "collect_dataset", "load_dataset"]
