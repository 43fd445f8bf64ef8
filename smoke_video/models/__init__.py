"""diffusers model components (ModelMixin + ConfigMixin) shared by the pipelines."""
