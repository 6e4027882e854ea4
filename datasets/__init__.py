"""Dataset readers and generators.

``datasets.synthetic`` is the procedural greenhouse digital twin (issue 2); readers of
recorded data sets live beside it. The package is importable from the repository root only;
it does not shadow the Hugging Face ``datasets`` library for code outside this repository.
"""
