"""cellmig-shapes: domain types for cellmig, registered through the `cellmig.domains` entry points."""
