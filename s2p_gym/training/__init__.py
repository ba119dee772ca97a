"""Training loops of the learned models (the behaviour SAC lives in s2p_gym.policies)."""
