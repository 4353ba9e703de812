"""Training and evaluation of the GAT allocator: the recipe, its teacher and imitation data,
the batched simulator, the benchmark and its reference cache. The server imports none of it
(an import-linter contract in ``pyproject.toml`` checks that)."""
