"""The state-only demo spec, shipped with the package as ``ilflow_hub.datasets_spec``.

``ilflow_demos.schema.json`` is the machine-checked part; ``README.md`` is the page for
humans; ``example/`` is a small conforming dataset.
"""
