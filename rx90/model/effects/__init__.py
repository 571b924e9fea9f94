"""The catalogue of candidate effects a model may lack (pysindy-style library: columns and names from one
generator) and the context they are evaluated in."""

from rx90.model.effects.terms import (
    EffectContext, EffectTerm, candidate_terms, effect_context, list_candidates, model_context,
    term_from_spec)

__all__ = [
    "EffectContext", "EffectTerm", "candidate_terms", "effect_context", "list_candidates",
    "model_context", "term_from_spec"]
