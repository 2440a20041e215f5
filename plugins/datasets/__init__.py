"""Dataset source plugins: real datasets in their own layouts (the ``dataset`` stage)."""
