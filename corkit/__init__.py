"""corkit: safe reinforcement learning from reward-expert and safe-expert demonstrations."""

__version__ = "0.1.0"
