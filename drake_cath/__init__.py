"""drake_cath: contact-aware planning of pre-bent guidewires and catheters, built on Drake."""

__version__ = "0.1.0"
