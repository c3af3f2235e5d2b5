"""Reproducing the paper's Tables 2-6 and Figures 2-10: experiment configs (``spec``), the
render cache (``cache``), the renders a table needs (``runner``, ``tables``), the results and
their markdown (``experiment``, ``markdown``), the paper's own numbers (``paper_numbers``) and
the figures (``figures``). ``hairjax experiment`` is the command line; ``run_experiment`` and
``make_figures`` are the API.

Submodules import jax lazily through the renderer, so ``import hairjax.experiments.spec`` alone
stays cheap.
"""

__all__ = ["make_figures", "run_experiment"]


def run_experiment(*args, **kwargs):
    """See :func:`hairjax.experiments.experiment.run_experiment`."""
    from hairjax.experiments.experiment import run_experiment as run

    return run(*args, **kwargs)


def make_figures(*args, **kwargs):
    """See :func:`hairjax.experiments.figures.make_figures`."""
    from hairjax.experiments.figures import make_figures as make

    return make(*args, **kwargs)
