"""Closed-loop inference: the cached-stream engine, schema decoding, compiled passes, interventions, records."""
