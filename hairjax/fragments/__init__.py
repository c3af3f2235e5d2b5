"""Fragment-state primitives that traversal fills and the render layer reads.

``at`` (adaptive transparency of one sample), ``klist`` (the ascending k-closest list insert),
``sparse`` (a per-slot function run only on the slots a mask selects). Nothing here knows about
trees or walks: the layer sits below ``hairjax.traverse``.
"""
