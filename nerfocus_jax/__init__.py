"""nerfocus_jax: defocus novel view synthesis through a thin-lens cone."""
