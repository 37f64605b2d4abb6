"""Learning: the gymnasium tracking environments (single and vector), their rewards,
and PPO training (stable-baselines3, the ``train`` extra).

Sits above :mod:`agiletrack.experiments`; nothing below imports it."""
