"""Harnesses the tests and the benchmarks share, kept out of the installed package: the fault matrix's
rehearsal under kill -9, blackouts, floods, forgeries and replays (:mod:`tests.harness.faults`), and the
command line of a `corobot rehearse` run (:mod:`tests.harness.rehearsal`)."""
