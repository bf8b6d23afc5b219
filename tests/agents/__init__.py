"""Tests of the agents package (PPO training, evaluation, CLI)."""
