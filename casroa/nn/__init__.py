"""Neural networks: a framework-free MLP, its CasADi embedding, training (PyTorch) and files."""

from casroa.nn.embed import mlp_expression as mlp_expression
from casroa.nn.io import load_mlp as load_mlp
from casroa.nn.io import save_mlp as save_mlp
from casroa.nn.mlp import MLP as MLP
from casroa.nn.mlp import Layer as Layer
from casroa.nn.torch_bridge import mlp_from_torch as mlp_from_torch
from casroa.nn.torch_bridge import mlp_to_torch as mlp_to_torch
from casroa.nn.train import TrainingResult as TrainingResult
from casroa.nn.train import TrainingSettings as TrainingSettings
from casroa.nn.train import train_mlp as train_mlp

__all__ = ["Layer", "MLP", "TrainingResult", "TrainingSettings", "load_mlp", "mlp_expression", "mlp_from_torch",
           "mlp_to_torch", "save_mlp", "train_mlp"]
