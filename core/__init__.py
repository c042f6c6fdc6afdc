"""Speech-to-gesture core: data layer, generators and command line. Never imports bpy."""
