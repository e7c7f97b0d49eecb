"""Experiments: the paper's §6 run (``paper``), its configuration
(``config``), Algorithm 1's data runs (``authority``), the authority report
(``authority_report``), the u^a_max sweep (``sweep``) and a plain-loop
Algorithm 3 that checks the diagram (``plain_loop``)."""
