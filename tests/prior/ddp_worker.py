"""Run under torchrun by test_train: train a few steps, then write each rank's weights."""

import os
import sys
from pathlib import Path

import torch

import prior.train as module
from prior.train import PriorModel, load_config, train

config_path, views, out = sys.argv[1:4]
config = load_config(config_path)
rank = int(os.environ["RANK"])
out = Path(out)
if rank == 0:
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    torch.save(PriorModel(config.decoder).state_dict(), out / "initial.pt")

captured = {}
real = module.PriorModel


class Capturing(real):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        captured["model"] = self


module.PriorModel = Capturing
train(config, [Path(views)], out, progress=False)
torch.save(captured["model"].state_dict(), out / f"rank{rank}.pt")
