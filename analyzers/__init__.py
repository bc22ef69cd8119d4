"""What drives the pipeline: the live analyzer (``live``), offline analysis and review to Rerun
(``offline``, ``review``, ``rerun_sink``), evaluation and plots (``evaluate``, ``plots``), model
files (``model_files``), the bench (``bench``), and their commands (``commands``: demo, encode,
review, train, evaluate, analyze, bench).

Modules are imported by name; importing this package loads none of them (nor rerun or zenoh).
"""
