"""Motion-capture adapters: one interface (`base.MocapAdapter`), one module per system."""
