// The crane's further travel axes on the page: one block per axis and kind, from a template.
//
// The trolley is the axis of the page's own displays: a sample and GET state carry its
// numbers at their top level (the one-axis view). Every further axis the crane has (GET
// state's `supervisor.axes`, in its order; "bridge", or any name the profile gives) gets a
// copy of each kind's <template>: a status block, a plot section. In a template an element
// whose id depends on the axis says so in `data-id`, with `*` for the axis's name
// ("st-*-state" is "st-bridge-state" for the bridge), and `data-axis-title` marks where
// the axis's title goes. A one-axis crane gets no copy at all.

export const ONE_AXIS_VIEW = "trolley";

/** The axes of a SupervisorStatus besides the trolley, in the gateway's order. */
export function furtherAxes(status) {
  return Object.keys(status.axes ?? {}).filter((name) => name !== ONE_AXIS_VIEW);
}

/** An axis's name as a title: "bridge" -> "Bridge". */
export function axisTitle(name) {
  return name.charAt(0).toUpperCase() + name.slice(1);
}

/** A copy of `template` for `axis`: its ids and titles filled in. */
function copyFor(template, axis) {
  const block = template.content.firstElementChild.cloneNode(true);
  for (const element of [block, ...block.querySelectorAll("[data-id]")]) {
    if (element.dataset.id) {
      element.id = element.dataset.id.replace("*", axis);
      delete element.dataset.id;
    }
  }
  for (const element of [block, ...block.querySelectorAll("[data-axis-title]")]) {
    if ("axisTitle" in element.dataset) {
      element.textContent = axisTitle(axis);
    }
  }
  return block;
}

export class AxisBlocks {
  /**
   * @param {{template: HTMLTemplateElement, container: HTMLElement}[]} kinds each kind's
   *   template, and where its copies go (in the axes' order)
   */
  constructor(kinds) {
    this.kinds = kinds;
    this.names = [];
    this.blocks = new Map(); // axis -> its copy of each kind, in the kinds' order
  }

  /**
   * Copies for exactly the axes `names`, in their order: the new ones made, those of axes
   * the crane no longer has removed. Says which axes came and went.
   */
  sync(names) {
    if (names.join() === this.names.join()) {
      return { added: [], removed: [] };
    }
    const added = names.filter((name) => !this.blocks.has(name));
    const removed = this.names.filter((name) => !names.includes(name));
    for (const name of removed) {
      for (const block of this.blocks.get(name)) {
        block.remove();
      }
      this.blocks.delete(name);
    }
    for (const name of added) {
      this.blocks.set(name, this.kinds.map(({ template }) => copyFor(template, name)));
    }
    this.kinds.forEach(({ container }, kind) => {
      container.append(...names.map((name) => this.blocks.get(name)[kind]));
    });
    this.names = [...names];
    return { added, removed };
  }
}
