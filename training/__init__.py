"""Stage 1 and training: UI-understanding and world-model datasets from real transitions, the
stage-2 trajectory dataset from ``websynth export`` files, and the LoRA curriculum trainer.

Builders (plain functions with a progress callback; the CLI is a thin layer over them):
``training.textui.build_textui`` (async: a teacher answers), ``training.world_model.build_world_model``,
``training.trajectories.build_trajectories``. Trainer: ``training.trainer.train(config)``.
"""
