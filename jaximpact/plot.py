"""Matplotlib figures of fits and sweeps (matplotlib is imported lazily: `pip install jaximpact[plot]`)."""
