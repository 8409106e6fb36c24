"""Built-in backbones: dino, stego, multiscale."""
