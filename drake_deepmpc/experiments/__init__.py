"""Experiments: the paper's §6 run (``paper``), its configuration
(``config``), every robot it selects, each making its model and
its plant (``robots``), Algorithm 1's data
runs for ``--ua-max auto`` (``authority``), the learning-authority and
solver reports printed after a run (``authority_report``,
``solver_report``), the u^a_max sweep (``sweep``), tube, observer, Deep,
hybrid and oracle MPC tuned alike on tuning seeds and compared on held-out
ones (``fair_study``), the built-in MLP against a torch network of one's own
(``feature_map_study``), the long soak run with
set-point changes and faults (``soak``) and a plain-loop Algorithm 3 that
checks the diagram and times its parts (``plain_loop``)."""
