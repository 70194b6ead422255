# The paper's setting: real datasets (set the roots), the paper's image sizes (section 4.1).
flavour: paper
datasets:
  vigor: {root: /path/to/VIGOR, labels: corrected}
  cvusa: {root: /path/to/CVUSA}
  cvact: {root: /path/to/CVACT}
prepare:
  sizes:
    vigor: {aerial_px: 384, pano_size: [384, 768], stage2_m_per_px: 0.168}
    cvusa: {aerial_px: 384, pano_size: [140, 768], stage2_m_per_px: 0.530}
    cvact: {aerial_px: 384, pano_size: [140, 768], stage2_m_per_px: 0.190}
  cross_dataset_m_per_px: 0.190
