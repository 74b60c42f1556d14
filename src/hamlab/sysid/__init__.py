"""System identification and characterisation: from recorded data to models."""
