"""Learned Go2 locomotion: joystick PPO policy (train / evaluate / inference)."""
