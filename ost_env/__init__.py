"""OST-Sim's Gymnasium environment (planned): ``gymnasium.make("OST-Urban-v0")`` over
simgen scenes, observations of in-sight pairs (visual + noisy sensor tracks) and
out-of-sight noisy tracks, with exact ground truth. Not implemented yet."""
