"""The learning agents (shared by the trainer and the planner): state encoding, actions, reward, the
model file, the numpy policy, and (torch, training only) DQN and tabular Q-learning.

What a robot needs (``policy``, ``model``, ``encoding``, ``actions``, ``reward``) imports numpy only;
``dqn`` imports torch and is loaded by the trainer alone.
"""
