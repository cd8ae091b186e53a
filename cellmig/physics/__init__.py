"""The seed model's physics: reductions, traction laws, flow rules, substrates, terms."""
from . import flow_rules, reductions, substrates, traction_laws  # noqa: F401
