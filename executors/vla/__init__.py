"""A learned tiny VLA head for the Panda: trained by behaviour cloning, shipped as an orbax checkpoint."""
