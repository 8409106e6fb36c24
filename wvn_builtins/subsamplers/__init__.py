"""Built-in subsamplers: slic, stego_knn, random."""
