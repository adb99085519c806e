"""Campaigns: allocator x manoeuvre x failure x uncertainty sweeps of ``vtol-sim run`` on dask.distributed.

``vtol-sim campaign FILE --out DIR`` (:mod:`ground.campaign.cli`). One module per job:

- :mod:`ground.campaign.spec`: the campaign file, validated (errors name file, key and reason);
- :mod:`ground.campaign.plan`: its runs, their stable ``run_id`` and their seeded draws (truth override, failure
  time), and the ``vtol-sim run`` command that reproduces each;
- :mod:`ground.campaign.task`: one run on a worker (a ``vtol-sim run`` subprocess on a free instance, from file
  contents, its kept files sent back);
- :mod:`ground.campaign.execute`: the cluster (a LocalCluster or an existing scheduler), submission, the progress
  bar, writing each result as it arrives, ``--resume``;
- :mod:`ground.campaign.results`: rows (every scalar leaf of summary.json as a dotted column) and the table
  (``results.parquet``, ``results.csv``);
- :mod:`ground.campaign.verdict`: ``verdict.json``, the paired comparisons against a reference allocator and the
  rankings (docs/campaign-verdict.md);
- :mod:`ground.campaign.ranking`: the sections report.md leads with (ranking, success, failures by cause);
- :mod:`ground.campaign.report`: ``report.md`` and its figures.

Nothing here is imported by ``vtol-sim run``: dask, pandas, pyarrow and tqdm are imported only by a campaign.
"""
