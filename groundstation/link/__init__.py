"""Vehicle links: one interface (`base.VehicleLink`), one module per protocol stack."""
