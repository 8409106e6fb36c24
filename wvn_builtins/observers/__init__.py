"""Built-in observers: rerun (a run as a Rerun recording; needs the extra wvn-plugins[viz])."""
