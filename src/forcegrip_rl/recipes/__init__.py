"""Entry points: ``python -m forcegrip_rl.recipes.ppo`` (training) and ``.evaluate`` (Table 2, can squeeze).

``config`` holds the typed recipe configuration; ``ppo.train(cfg)`` is the training function the
CLI wraps.
"""
