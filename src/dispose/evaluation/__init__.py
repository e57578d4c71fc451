"""evaluation layer."""
from dispose.evaluation.association import (AssociationConfig, AssociationEvaluator, AssociationResult,
                                            FrameAssociation, frame_association)
from dispose.evaluation.joints14 import (HEAD_CONSTANTS, HeadConstants, coco17_to_14, panoptic15_to_14,
                                         release_shelf_base, release_shelf_top_head)
from dispose.evaluation.pcp import (BONE_GROUPS, PCP_PARTS, DualPcpEvaluator, PcpBothResult, PcpConfig,
                                    PcpEvaluator, PcpResult, correct_parts)
from dispose.evaluation.pose_metrics import (DetectionEvalConfig, DetectionRecords, PoseEvalResult, PoseEvaluator,
                                             ThresholdAP, average_precision, distinct_recall, evaluate_poses,
                                             greedy_true_positives, matched_mean_distance, pose_distance_matrix,
                                             summarize_records)
from dispose.evaluation.root_metrics import RootEvalResult, RootEvaluator, gt_roots_from_poses
from dispose.evaluation.tables import (format_association_table, format_bone_group_table, format_pcp_table,
                                       format_pose_table, format_root_pose_table, format_root_table, render_table)

__all__ = [
    "AssociationConfig", "AssociationEvaluator", "AssociationResult", "FrameAssociation", "frame_association",
    "HEAD_CONSTANTS", "HeadConstants", "coco17_to_14", "panoptic15_to_14", "release_shelf_base",
    "release_shelf_top_head",
    "BONE_GROUPS", "PCP_PARTS", "DualPcpEvaluator", "PcpBothResult", "PcpConfig", "PcpEvaluator", "PcpResult",
    "correct_parts",
    "DetectionEvalConfig", "DetectionRecords", "PoseEvalResult", "PoseEvaluator", "ThresholdAP",
    "average_precision", "distinct_recall", "evaluate_poses", "greedy_true_positives", "matched_mean_distance",
    "pose_distance_matrix", "summarize_records",
    "RootEvalResult", "RootEvaluator", "gt_roots_from_poses",
    "format_association_table", "format_bone_group_table", "format_pcp_table", "format_pose_table",
    "format_root_pose_table", "format_root_table", "render_table",
]
