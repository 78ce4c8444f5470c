"""The experiment layer: the Trainer loop, evaluation, checkpoints, run directories, plots."""
