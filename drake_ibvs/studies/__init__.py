"""Studies: the layer that runs the experiments and produces their findings (the stability
analysis, the reproduction of the paper). It imports from ``stability``, ``simulation``, ``loop``
and ``reporting`` (the figures and the findings classes); ``reporting`` never imports it."""
