"""The release manifest of LiteMatch checkpoints, shipped as ``litematch_sdk.weights_manifest``.

One ``<name>.json`` per released checkpoint (validated against ``schema.json``); checkpoint
files shipped with the package live in ``files/``. See README.md and `litematch_sdk.weights`.
"""
