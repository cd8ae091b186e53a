"""cellmig: continuum models of collective cell migration on substrates of varying stiffness."""
__version__ = "0.1.0"
