"""Task heads on the BEV feature: CenterPoint detection and BEVFusion map segmentation."""
