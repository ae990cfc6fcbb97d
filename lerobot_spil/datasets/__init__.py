"""Datasets in the project schema: schema, play collector, CALVIN converter, language annotation."""
