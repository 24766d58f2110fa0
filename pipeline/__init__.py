"""The closed loop in miniature: collect, train the world model and the reward, synthesize, train
the policy, evaluate on held-out seeds, report (``websynth pipeline CONFIG``; see docs/architecture.md)."""
