"""Built-in plugins of wvn-plugins, registered through entry points like any third party."""
