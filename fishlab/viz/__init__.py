"""Everything drawn or tabulated, and no physics.

* :mod:`~fishlab.viz.style` — one look for every figure, the plot vocabulary
  (``plot_trial``, ``plot_reference``), figure sizes, ``save_figure``;
* :mod:`~fishlab.viz.figures` — the paper's Figs. 4-8;
* :mod:`~fishlab.viz.drawings` — Fig. 1 (robot geometry); :mod:`~fishlab.viz.diagram` — Fig. 2;
* :mod:`~fishlab.viz.identification`, :mod:`~fishlab.viz.yaw`, :mod:`~fishlab.viz.claims_map` —
  notebook figures;
* :mod:`~fishlab.viz.live_view` — the live session's view in a notebook;
* :mod:`~fishlab.viz.tables` — every Markdown table (one helper, ``rows_markdown``).

May import: everything below it (core, pipelines, experiment). Nothing imports it but the
notebooks and the applications (:mod:`fishlab.cli`, :mod:`fishlab.reproduce`, the subpackages'
command lines).
"""
