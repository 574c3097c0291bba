"""The built-in modalities, one module each (``featurize.registry`` lists them by module name
without importing them; each registers its ``Modality`` when imported)."""
