"""The benchmark harness of ``furuta bench`` and the bare relay chain it measures against."""
