"""The application: running a config, a sweep, a fit; the executor of independent runs; run folders."""
