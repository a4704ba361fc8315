"""The study room: running the paper's sweep (experiment, executors), calibrating the world regime against the
paper's lawnmower gains (calibrate), and reporting a study (report: figures, summary and the paper's claims)."""
