"""Simulated annotators drive the real service over HTTP (``recouple simulate``,
:mod:`.http_loop`), beside the batch benchmark on the same data (:mod:`.batch_reference`);
:mod:`.plan` holds the run sizes."""
