//! SemanticKITTI / SemanticPOSS formats (in progress).
