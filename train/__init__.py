"""The MVV-IN agent (paper Sec. III.B-III.E, Table I) and its training on cached features.

``env`` steps many episodes at once on the state graph; ``model`` holds the processor registry
and the aggregation network; ``learners`` the ``a3c`` and ``savn`` updates; ``driver`` the
training loop with checkpoints; ``policy`` what evaluation reuses.
"""
