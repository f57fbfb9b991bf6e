"""The pprobot command: offline experiment, gain check, bag record/play/report."""
